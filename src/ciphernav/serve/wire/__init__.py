"""What crosses the wire, the same on both sides: envelopes (`envelope`), session
authentication (`auth`), byte shapes of serialised OpenFHE objects (`shapes`), refusals
(`errors`) and the Program bundle (`bundle`). `PROTOCOL.md` beside this file gives the byte
layouts, the endpoints and the handshake."""
