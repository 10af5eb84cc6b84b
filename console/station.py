"""Who controls the change at a station: one operator page, every other page an observer (SPEC 9).

The change (its stages and times, a new change) and a replay's playback are
the session's, shared by every page, and only the operator's page may change
them. A page becomes the operator:

- by being the first page from the station's own machine (loopback) while
  there is no operator: a console on its own station needs no code;
- by taking control with the operator code printed at start-up, from any
  page: the previous operator becomes an observer (the hand-over is explicit,
  both pages are told);
- an operator may hand control back; a page that closes leaves no operator.

Pure of sockets and viser: the view asks it and tells it; it is thread-safe.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import secrets
import threading
from enum import StrEnum

log = logging.getLogger(__name__)
OPERATOR_CODE_DIGITS = 6


class Role(StrEnum):
    OPERATOR = "operator"
    OBSERVER = "observer"


def new_operator_code() -> str:
    """A random code of OPERATOR_CODE_DIGITS digits, for the station's terminal."""
    return "".join(secrets.choice("0123456789") for _ in range(OPERATOR_CODE_DIGITS))


def is_loopback(address: str | None) -> bool:
    """The page is on the station's own machine (an unknown address is not)."""
    if not address:
        return False
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return False


class Station:
    """The pages connected and which one is the operator."""

    def __init__(self, operator_code: str) -> None:
        self.operator_code = operator_code
        self._lock = threading.Lock()
        self._operator: int | None = None
        self._pages: dict[int, str | None] = {}  # page -> its address

    @property
    def operator(self) -> int | None:
        with self._lock:
            return self._operator

    def role(self, page: int) -> Role:
        with self._lock:
            return Role.OPERATOR if page == self._operator else Role.OBSERVER

    def connected(self, page: int, address: str | None) -> Role:
        """A new page: the operator if it is the first from the station while there is none."""
        with self._lock:
            self._pages[page] = address
            if self._operator is None and is_loopback(address):
                self._operator = page
                log.info("page %d (%s, the station's own) is the operator", page, address)
                return Role.OPERATOR
        log.info("page %d (%s) is an observer", page, address)
        return Role.OBSERVER

    def disconnected(self, page: int) -> None:
        with self._lock:
            self._pages.pop(page, None)
            if self._operator == page:
                self._operator = None
                log.info("page %d, the operator, closed: no operator until one takes control", page)

    def take_control(self, page: int, code: str) -> int | None:
        """Make ``page`` the operator if ``code`` is the operator code; the page that was (or
        None). Raises PermissionError for a wrong code."""
        if not hmac.compare_digest(code.strip().encode(), self.operator_code.encode()):
            log.warning("page %d gave a wrong operator code", page)
            raise PermissionError("wrong operator code")
        with self._lock:
            if page not in self._pages:
                raise PermissionError("the page is not connected")
            previous, self._operator = self._operator, page
        log.info(
            "page %d took control%s", page, "" if previous is None else f" from page {previous}"
        )
        return None if previous == page else previous

    def hand_back(self, page: int) -> bool:
        """The operator gives up control (then nobody is the operator); False if ``page`` was not
        the operator."""
        with self._lock:
            if self._operator != page:
                return False
            self._operator = None
        log.info("page %d handed control back: no operator", page)
        return True

    def allows(self, page: int | None, what: str) -> bool:
        """May ``page`` change the session (``what``, for the log)? Refusals are logged."""
        with self._lock:
            allowed = page is not None and page == self._operator
        if not allowed:
            log.warning(
                "ignored %s from page %s: only the operator changes the session", what, page
            )
        return allowed


# Access (SPEC 9): bound to loopback, the console is the station's alone and needs no token; bound
# to any other address, every page's websocket must carry the token, as ws://host:port/access/TOKEN
# (viser's page takes its websocket's address from ?websocket=). Without it nothing is sent and the
# connection is closed.
TOKEN_ENV = "DEMOLITION_CONSOLE_TOKEN"
ACCESS_PATH = "/access/"


def needs_token(host: str) -> bool:
    """Is the console reachable from other machines when it listens on ``host``?"""
    if host in ("localhost", "localhost.localdomain"):
        return False
    return not is_loopback(host)


def new_token() -> str:
    return secrets.token_urlsafe(18)


class Access:
    """The access token every page's websocket must carry."""

    def __init__(self, token: str) -> None:
        if not token or any(c in token for c in "/?#% "):
            raise ValueError("an access token is a non-empty word without / ? # % or spaces")
        self.token = token

    @property
    def websocket_path(self) -> str:
        return ACCESS_PATH + self.token

    def allows(self, path: str, address: str | None) -> bool:
        """May a websocket opened on ``path`` connect? Refusals are logged, never the token."""
        given = path.partition("?")[0]
        allowed = given.startswith(ACCESS_PATH) and hmac.compare_digest(
            given[len(ACCESS_PATH) :].encode(), self.token.encode()
        )
        if not allowed:
            log.warning("refused a page from %s: no valid access token", address)
        return allowed

    def page_url(self, host: str, port: int) -> str:
        """The URL that opens the console's page with the token in its websocket's address."""
        return f"http://{host}:{port}/?websocket=ws://{host}:{port}{self.websocket_path}"
