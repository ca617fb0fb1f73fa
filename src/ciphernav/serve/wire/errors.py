"""The server's error vocabulary: every refusal is a JSON body with a code, a message, a status.

Body: ``{"error": {"code": "bad_envelope", "message": "..."}}``. The drone client turns these
back into `ServeError` with the same fields.
"""

from __future__ import annotations


class ServeError(Exception):
    """A refused request: HTTP status, a stable machine-readable code and a clear message."""

    def __init__(self, status: int, code: str, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message

    def body(self) -> dict[str, dict[str, str]]:
        """The JSON error body."""
        return {"error": {"code": self.code, "message": self.message}}
