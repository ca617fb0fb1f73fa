"""The encrypted navigation service, split along the trust boundary.

- `serve.wire` (both sides): envelopes, authentication (Ed25519, X25519, HKDF, MACs),
  enrolment and signed request heads (`identity`), exact byte skeletons of serialised
  OpenFHE objects, refusals, the Program bundle; `wire/PROTOCOL.md` has the byte layouts,
  enrolment and the handshake.
- `serve.server` (the server): the FastAPI app, the gate every request passes before its body
  is read (signed heads, rates, bytes in flight, streamed bodies), sessions, the key cache,
  the models it serves, a server in a child process.
- `serve.drone` (the drone): the client, the only holder of the secret key; encrypted flights;
  the demo.

Only public material crosses the wire (context, public and evaluation keys, ciphertexts), and
only between enrolled drones and the server they pinned.
Server code imports neither drone code nor `sim` (an import contract says so); nothing here
imports torch or training code.
"""
