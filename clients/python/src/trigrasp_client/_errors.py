"""The client's exceptions."""

from __future__ import annotations

from typing import Optional


class TrigraspError(Exception):
    """The server answered with an error (or with something that is not a trigrasp answer).

    ``status`` is the HTTP status; ``code`` and ``message`` come from the server's error JSON
    ``{"error": {"code", "message"}}`` (``code`` is ``None`` when the body was not that JSON,
    ``"invalid_response"`` when a success answer could not be read); ``retry_after`` is the
    ``Retry-After`` header in seconds, where there was one; ``request_id`` the answer's
    ``x-request-id``.
    """

    def __init__(
        self,
        status: int,
        code: Optional[str],
        message: str,
        retry_after: Optional[float] = None,
        request_id: Optional[str] = None,
    ) -> None:
        self.status = status
        self.code = code
        self.message = message
        self.retry_after = retry_after
        self.request_id = request_id
        super().__init__(status, code, message, retry_after)

    def __str__(self) -> str:
        text = f"HTTP {self.status}"
        if self.code:
            text += f" {self.code}"
        text += f": {self.message}"
        if self.retry_after is not None:
            text += f" (retry after {self.retry_after:g} s)"
        if self.request_id:
            text += f" [x-request-id {self.request_id}]"
        return text

    def __repr__(self) -> str:
        return (
            f"TrigraspError(status={self.status!r}, code={self.code!r}, "
            f"message={self.message!r}, retry_after={self.retry_after!r})"
        )


class TrigraspUnavailable(ConnectionError):
    """The server could not be reached: refused, unknown host, reset, or timed out."""

    def __init__(self, url: str, reason: str) -> None:
        self.url = url
        self.reason = reason
        super().__init__(f"trigrasp at {url} cannot be reached: {reason}")
