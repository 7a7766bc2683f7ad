"""Who may use a running workbench: the access token and the Origin check (no viser here).

Every HTTP request and every websocket handshake passes :meth:`AccessPolicy.check` first
(:mod:`workbench.viser_guard` puts it in front of viser). A request is let through when

- it carries the token, as Jupyter does: ``?token=…`` in the URL (the printed one), the cookie
  the server sets on the first page served with a valid token (``HttpOnly``,
  ``SameSite=Strict``; this is how the page's own websocket, whose URL viser builds without the
  query string, carries it), or an ``Authorization: token …`` header (scripts); and
- for a websocket, its ``Origin`` (which browsers always send and pages cannot forge) is this
  server: ``localhost``, ``127.0.0.1`` or ``[::1]`` on the served port, the bound address, for
  ``0.0.0.0`` this machine's addresses and names, or an origin allowed with ``--allow-origin``
  (a reverse proxy's public URL). A handshake without ``Origin`` is not from a browser page
  and only needs the token.

Everything else is answered ``403 Forbidden`` with a line saying what is missing. Since viser
sends file downloads over the websocket, a download needs the token too.
"""

from __future__ import annotations

import hmac
import re
import secrets
import socket
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, quote, urlsplit

from safenet_core.errors import ConfigError

__all__ = [
    "AccessPolicy",
    "Refusal",
    "allowed_origins",
    "check_host",
    "is_loopback",
    "machine_addresses",
    "new_token",
    "normalize_origin",
    "validate_token",
]

_TOKEN_CHARS = re.compile(r"[A-Za-z0-9._~-]{8,256}")
_LOCAL_NAMES = frozenset({"localhost", "127.0.0.1", "[::1]"})
_ALL_INTERFACES = frozenset({"0.0.0.0", "::", ""})


def new_token() -> str:
    """A random token (192 bits, URL- and cookie-safe)."""
    return secrets.token_urlsafe(24)


def validate_token(token: str) -> str:
    """Check a user-chosen token.

    Args:
        token: The value of ``--token``.

    Raises:
        ConfigError: Shorter than 8 characters, longer than 256, or a character other than
            letters, digits and ``. _ ~ -`` (it goes into URLs and a cookie unescaped).
    """
    if not _TOKEN_CHARS.fullmatch(token):
        raise ConfigError(
            "`--token` must be 8 to 256 characters of letters, digits and . _ ~ - "
            "(leave it out for a random one)"
        )
    return token


def normalize_origin(origin: str) -> str:
    """``scheme://host[:port]`` in lower case, as browsers send it in ``Origin``.

    Args:
        origin: The value of ``--allow-origin``, e.g. ``https://workbench.example.org``.

    Raises:
        ConfigError: Not an http(s) origin (a path, a query, ``*`` and ``null`` are refused).
    """
    text = origin.strip().rstrip("/").lower()
    parts = urlsplit(text)
    if (
        parts.scheme not in ("http", "https")
        or not parts.hostname
        or parts.path
        or parts.query
        or parts.fragment
        or parts.username is not None
    ):
        raise ConfigError(
            f"`--allow-origin` {origin!r} is not an origin: give scheme://host[:port], "
            "e.g. https://workbench.example.org"
        )
    return text


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the server on this machine."""
    return host in ("127.0.0.1", "localhost", "::1") or host.startswith("127.")


def check_host(host: str) -> None:
    """Refuse a ``--host`` this machine cannot listen on, before the server starts.

    viser's server thread ends without a word when the host does not resolve or is not one of
    this machine's addresses (it tries 1,000 ports, then stops), and its start then waits forever;
    a name past DNS's 63-character label printed a traceback besides. So the host is resolved and
    each of its addresses bound once (port 0, closed at once), as the server will bind them.

    Raises:
        ConfigError: It does not resolve, or an address of it is not this machine's.
    """
    shown = f"{host[:60]}…" if len(host) > 60 else host
    try:
        infos = socket.getaddrinfo(host or None, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (OSError, UnicodeError) as e:
        why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise ConfigError(
            f"--host {shown!r} is not an address or a name this machine resolves ({why}); "
            "use 127.0.0.1 (this machine), 0.0.0.0 (every interface) or one of its addresses"
        ) from None
    for family, kind, proto, _, address in infos:
        try:
            with socket.socket(family, kind, proto) as probe:
                probe.bind(address)
        except OSError as e:
            raise ConfigError(
                f"cannot listen on --host {shown!r} (address {address[0]}): {e.strerror or e}; "
                "use 127.0.0.1 (this machine), 0.0.0.0 (every interface) or one of its addresses"
            ) from None


def machine_addresses() -> list[str]:
    """This machine's IPv4 addresses other than loopback (for ``--host 0.0.0.0``).

    From the host name's addresses and the address of the default route (a UDP socket is
    connected to a documentation address; no packet is sent).
    """
    found: set[str] = set()
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            found.add(str(info[4][0]))
    except OSError:
        pass
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))
            found.add(str(s.getsockname()[0]))
    except OSError:
        pass
    return sorted(a for a in found if not a.startswith("127.") and a != "0.0.0.0")


def _served_names(host: str) -> frozenset[str]:
    names = set(_LOCAL_NAMES)
    if host in _ALL_INTERFACES:
        names.update(machine_addresses())
        for name in (socket.gethostname(), socket.getfqdn()):
            if name:
                names.add(name.lower())
    elif not is_loopback(host):
        names.add(f"[{host.lower()}]" if ":" in host else host.lower())
    return frozenset(names)


@dataclass(frozen=True)
class Refusal:
    """Why a request was refused.

    Attributes:
        reason: One line for the HTTP answer and the server's log.
        origin: The request's ``Origin`` (``""`` when none).
    """

    reason: str
    origin: str = ""


@dataclass
class AccessPolicy:
    """The token and the origins one workbench accepts.

    Args:
        host: The interface the server binds (decides which host names are this server).
        token: The token every request must carry; ``None`` (``--no-token``): none needed.
        allow_origins: Extra origins allowed to open the websocket (normalized).
        on_refusal: Called once per distinct refusal (reason and origin), e.g. to print it.
    """

    host: str
    token: str | None
    allow_origins: frozenset[str] = frozenset()
    on_refusal: Callable[[Refusal], None] | None = None
    _names: frozenset[str] = field(init=False, repr=False)
    _reported: set[tuple[str, str]] = field(init=False, repr=False, default_factory=set)

    def __post_init__(self) -> None:
        self._names = _served_names(self.host)

    def cookie_name(self, port: int) -> str:
        """The token cookie's name: cookies are per host, not per port, so it names the port."""
        return f"safenet-workbench-{port}"

    def url(self, host: str, port: int) -> str:
        """``http://host:port/`` with ``?token=…`` when a token is needed."""
        shown = f"[{host}]" if ":" in host else host
        query = f"?token={quote(self.token, safe='')}" if self.token else ""
        return f"http://{shown}:{port}/{query}"

    def origin_allowed(self, origin: str, port: int) -> bool:
        """Whether a page from ``origin`` may open this server's websocket.

        Args:
            origin: The ``Origin`` header.
            port: The port the request came in on.
        """
        text = origin.strip().lower()
        if text in self.allow_origins:
            return True
        try:
            parts = urlsplit(text)
            origin_port = parts.port
        except ValueError:
            return False
        if parts.scheme not in ("http", "https") or not parts.hostname:
            return False
        if origin_port is None:
            origin_port = 443 if parts.scheme == "https" else 80
        name = parts.netloc.rsplit(":", 1)[0] if parts.port is not None else parts.netloc
        return name in self._names and origin_port == port

    def presented_token(self, path: str, headers: Mapping[str, str], port: int) -> tuple[str | None, bool]:
        """The token a request carries, and whether it came in the cookie.

        Args:
            path: The request target (path and query).
            headers: The request headers.
            port: The port the request came in on.
        """
        query = parse_qs(urlsplit(path).query)
        if query.get("token"):
            return query["token"][0], False
        auth = headers.get("Authorization", "")
        scheme, _, value = auth.partition(" ")
        if scheme.lower() in ("token", "bearer") and value.strip():
            return value.strip(), False
        cookie = SimpleCookie()
        try:
            cookie.load(headers.get("Cookie", ""))
        except CookieError:
            return None, False
        morsel = cookie.get(self.cookie_name(port))
        return (morsel.value, True) if morsel is not None else (None, False)

    def check(self, path: str, headers: Mapping[str, str], port: int) -> Refusal | None:
        """``None`` when the request may go on, else why not.

        Args:
            path: The request target (path and query).
            headers: The request headers.
            port: The port the request came in on.
        """
        websocket = "websocket" in headers.get("Upgrade", "").lower()
        origin = headers.get("Origin")
        refusal = None
        if websocket and origin is not None and not self.origin_allowed(origin, port):
            refusal = Refusal(
                f"websocket from Origin {origin} refused: it is not this server "
                "(a reverse proxy's public URL can be allowed with --allow-origin)",
                origin,
            )
        elif self.token is not None:
            given, _ = self.presented_token(path, headers, port)
            if given is None or not hmac.compare_digest(given.encode(), self.token.encode()):
                what = "websocket" if websocket else "request"
                why = "without the access token" if given is None else "with a wrong access token"
                refusal = Refusal(
                    f"{what} {why} refused: open the URL that `safenet workbench` printed "
                    "(http://…/?token=…)",
                    origin or "",
                )
        if refusal is not None:
            self._report(refusal)
        return refusal

    def set_cookie(self, path: str, headers: Mapping[str, str], port: int) -> str | None:
        """The ``Set-Cookie`` value for an accepted request that brought the token in the URL.

        Args:
            path: The request target.
            headers: The request headers.
            port: The port the request came in on.
        """
        if self.token is None:
            return None
        given, from_cookie = self.presented_token(path, headers, port)
        if given is None or from_cookie:
            return None
        return f"{self.cookie_name(port)}={self.token}; Path=/; HttpOnly; SameSite=Strict"

    def _report(self, refusal: Refusal) -> None:
        key = (refusal.reason.split(":", 1)[0], refusal.origin)
        if self.on_refusal is None or key in self._reported or len(self._reported) >= 100:
            return
        self._reported.add(key)
        self.on_refusal(refusal)


def allowed_origins(origins: Iterable[str]) -> frozenset[str]:
    """``--allow-origin`` values, normalized (see :func:`normalize_origin`)."""
    return frozenset(normalize_origin(o) for o in origins)
