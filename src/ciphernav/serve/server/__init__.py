"""The navigation server: the FastAPI app (`app`), sessions (`sessions`), evaluation keys held
per session (`keycache`), the Programs it serves (`models`) and a server in a child process
(`process`). It holds only public material, and imports no drone code and no simulator."""
