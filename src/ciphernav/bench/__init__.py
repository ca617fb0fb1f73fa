"""Benchmarks: plaintext torch and encrypted latency of each network, keys, memory, bytes."""
