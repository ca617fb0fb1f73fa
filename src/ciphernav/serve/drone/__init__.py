"""The drone: the client that makes and keeps the secret key (`client`), encrypted flights in
a world that keeps moving (`flight`) and the end-to-end demo (`demo`)."""
