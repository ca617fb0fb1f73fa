"""The encrypted navigation service, split along the trust boundary.

- `serve.wire` (both sides): envelopes, authentication, byte shapes of serialised OpenFHE
  objects, refusals, the Program bundle; `wire/PROTOCOL.md` has the byte layouts and the
  handshake.
- `serve.server` (the server): the FastAPI app, sessions, the key cache, the models it serves,
  a server in a child process.
- `serve.drone` (the drone): the client, the only holder of the secret key; encrypted flights;
  the demo.

Only public material crosses the wire (context, public and evaluation keys, ciphertexts).
Server code imports neither drone code nor `sim` (an import contract says so); nothing here
imports torch or training code.
"""
