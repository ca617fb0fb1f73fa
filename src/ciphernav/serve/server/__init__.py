"""The navigation server: the FastAPI app (`app`), what a request must pass before its body is
read and how bodies are read (`gate`), sessions (`sessions`), evaluation keys held per session
(`keycache`), the Programs it serves (`models`) and a server in a child process (`process`).
It holds only public material, and imports no drone code and no simulator."""
