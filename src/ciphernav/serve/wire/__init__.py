"""What crosses the wire, the same on both sides: envelopes (`envelope`), signatures and
session authentication (`auth`), enrolment files and signed request heads (`identity`), exact
byte skeletons of serialised OpenFHE objects (`shapes`), refusals (`errors`) and the Program
bundle (`bundle`). `PROTOCOL.md` beside this file gives the byte
layouts, the endpoints and the handshake."""
