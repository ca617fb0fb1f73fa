"""The encrypted navigation service: wire format, FastAPI server, drone client, flights.

Only public material crosses it (context, public and evaluation keys, ciphertexts); the
secret key exists only in the drone client. Nothing here imports torch or training code.
"""
