"""HTTP downloads a team can trust: retried with exponential backoff on 429/5xx and dropped connections
(``Retry-After`` honoured), rate-limited, resumable through HTTP ``Range``, length-checked, and refused when
the server answers with the wrong kind of document (an HTML error page instead of data).

Bodies go to a ``.part`` file that the caller verifies and lands (``pipeline.fetch.landing``); nothing here
writes into the landing zone.
"""

from __future__ import annotations

import email.utils
import re
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import requests

_CONTENT_RANGE_RE = re.compile(r"^bytes (\d+)-(\d+)/(\d+|\*)$")


class FetchError(RuntimeError):
    """A download or a downloaded file that cannot be trusted; the message names the URL or file and why."""


class HttpStatusError(FetchError):
    """The server refused the request (a status that retrying will not change, or retries exhausted)."""

    def __init__(self, message: str, status: int):
        super().__init__(message)
        self.status = status


class ContentTypeError(FetchError):
    """The server sent a document of the wrong kind (e.g. an HTML error page instead of GRIB or CSV)."""


class _Retryable(Exception):
    def __init__(self, reason: str, retry_after_s: float | None = None):
        super().__init__(reason)
        self.reason, self.retry_after_s = reason, retry_after_s


def binary_content(content_type: str) -> bool:
    """Data files (GRIB, ``.idx``): anything but a web page or an API's JSON/XML error document."""
    ct = content_type.split(";")[0].strip().lower()
    return not (ct.startswith("text/html") or ct.endswith("json") or ct.endswith("xml"))


def csv_content(content_type: str) -> bool:
    """IEM's CSV answers come as ``text/plain`` (or ``text/csv``; a file download as octet-stream)."""
    ct = content_type.split(";")[0].strip().lower()
    return ct in ("", "text/plain", "text/csv", "application/csv", "text/comma-separated-values",
                  "application/octet-stream")


@dataclass(frozen=True)
class RetryPolicy:
    """How hard to try, and how gently."""

    max_attempts: int = 6
    """Tries per request before giving up (the first one included)."""
    backoff_s: float = 2.0
    """Wait before the second try; doubled for every further try (exponential backoff)."""
    max_backoff_s: float = 120.0
    """Upper bound of the exponential backoff."""
    max_retry_after_s: float = 900.0
    """A server asking to wait longer than this (``Retry-After``) is an error, not a wait."""
    min_interval_s: float = 1.0
    """Rate limit: at least this long between the starts of two requests of this client."""
    timeout_s: float = 120.0
    """Connect/read timeout of one request."""
    chunk_bytes: int = 1 << 16
    """Read size; what was read before a connection drops is kept for the resume (the last chunk is lost)."""


def parse_retry_after(value: str | None, now: datetime | None = None) -> float | None:
    """``Retry-After`` as seconds: either a number of seconds or an HTTP date."""
    if not value:
        return None
    value = value.strip()
    if value.isdigit():
        return float(value)
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - (now or datetime.now(UTC))).total_seconds())


class HttpClient:
    """One polite client per service: retries, backoff, a rate limit and statistics.

    ``sleep`` and ``clock`` are arguments so that tests can record the waits instead of sleeping them.
    """

    def __init__(self, policy: RetryPolicy | None = None, session: requests.Session | None = None,
                 sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.monotonic,
                 on_event: Callable[[dict], None] | None = None):
        self.policy = policy or RetryPolicy()
        self.session = session or requests.Session()
        self.session.headers.setdefault("User-Agent", "trajimitation-fetch/1")
        self.sleep, self.clock = sleep, clock
        self.on_event = on_event or (lambda d: None)
        self._last_start: float | None = None
        self.requests = 0
        self.retries = 0
        self.waits_s: list[float] = []

    # ---- the retry loop ------------------------------------------------------------------------
    def _throttle(self) -> None:
        if self._last_start is not None:
            wait = self.policy.min_interval_s - (self.clock() - self._last_start)
            if wait > 0:
                self.sleep(wait)
        self._last_start = self.clock()

    def _with_retries(self, what: str, attempt: Callable[[], object]):
        p = self.policy
        last = ""
        for n in range(1, p.max_attempts + 1):
            self._throttle()
            self.requests += 1
            try:
                return attempt()
            except _Retryable as exc:
                last, retry_after = exc.reason, exc.retry_after_s
            except (requests.ConnectionError, requests.Timeout) as exc:
                last, retry_after = f"connection failed: {type(exc).__name__}", None
            if n == p.max_attempts:
                break
            wait = min(p.max_backoff_s, p.backoff_s * 2 ** (n - 1))
            if retry_after is not None:
                if retry_after > p.max_retry_after_s:
                    raise FetchError(f"{what}: the server asks to retry after {retry_after:.0f} s "
                                     f"(more than {p.max_retry_after_s:.0f} s); try again later")
                wait = retry_after
            self.retries += 1
            self.waits_s.append(wait)
            self.on_event({"event": "retry", "what": what, "attempt": n, "reason": last, "wait_s": wait})
            self.sleep(wait)
        raise FetchError(f"{what}: gave up after {p.max_attempts} attempts; last: {last}")

    def _check_status(self, r: requests.Response, what: str, ok: tuple[int, ...]) -> None:
        if r.status_code in ok:
            return
        if r.status_code == 429 or r.status_code >= 500:
            raise _Retryable(f"HTTP {r.status_code}", parse_retry_after(r.headers.get("Retry-After")))
        raise HttpStatusError(f"{what}: HTTP {r.status_code} {r.reason}", r.status_code)

    @staticmethod
    def _check_type(r: requests.Response, what: str, content_ok: Callable[[str], bool]) -> None:
        ct = r.headers.get("Content-Type", "")
        if not content_ok(ct):
            raise ContentTypeError(f"{what}: the server sent Content-Type {ct!r}, not the expected data "
                                   f"(an error page?); nothing was written")

    # ---- whole files, resumable ----------------------------------------------------------------
    def download(self, url: str, part: Path, params: dict | None = None,
                 content_ok: Callable[[str], bool] = binary_content) -> int:
        """Download ``url`` into ``part``, resuming a ``part`` left by an earlier try (``Range``); return its
        size. The file is complete when this returns: the byte count matched the announced length."""
        part.parent.mkdir(parents=True, exist_ok=True)
        what = f"GET {url}" + (f"?{urllib.parse.urlencode(params, doseq=True)}" if params else "")

        def attempt() -> int:
            have = part.stat().st_size if part.exists() else 0
            headers = {"Accept-Encoding": "identity"}  # lengths are then the file's own
            if have:
                headers["Range"] = f"bytes={have}-"
            with self.session.get(url, params=params, headers=headers, stream=True,
                                  timeout=self.policy.timeout_s) as r:
                if r.status_code == 416 and have:
                    part.unlink()  # our partial file does not fit the server's: start over
                    raise _Retryable("HTTP 416 on resume: restarting the download")
                self._check_status(r, what, (200, 206))
                self._check_type(r, what, content_ok)
                if r.status_code == 206:
                    start, _, total = _content_range(r, what)
                    if start != have:
                        part.unlink()
                        raise _Retryable(f"resume answered from byte {start}, not {have}: restarting")
                    mode = "ab"
                else:
                    have, mode = 0, "wb"
                    total = _int_or_none(r.headers.get("Content-Length"))
                got = have
                with open(part, mode) as fh:
                    try:
                        for chunk in r.iter_content(self.policy.chunk_bytes):
                            fh.write(chunk)
                            got += len(chunk)
                    except (requests.exceptions.ChunkedEncodingError, requests.ConnectionError) as exc:
                        raise _Retryable(f"body cut off after {got} bytes ({type(exc).__name__}); "
                                         f"will resume") from None
                if total is not None and got != total:
                    raise _Retryable(f"body has {got} bytes, the server announced {total}; will resume")
                return got

        return self._with_retries(what, attempt)

    # ---- byte ranges ---------------------------------------------------------------------------
    def get_range(self, url: str, start: int, end: int | None) -> tuple[bytes, int | None]:
        """Bytes ``start..end`` (inclusive; ``None`` = to the end) and the file's total size. The server must
        answer 206 with exactly that range."""
        what = f"GET {url} bytes {start}-{'' if end is None else end}"

        def attempt() -> tuple[bytes, int | None]:
            headers = {"Range": f"bytes={start}-{'' if end is None else end}", "Accept-Encoding": "identity"}
            with self.session.get(url, headers=headers, stream=True, timeout=self.policy.timeout_s) as r:
                if r.status_code == 200:
                    raise FetchError(f"{what}: the server ignored the Range request (HTTP 200, whole file); "
                                     f"byte-range subsetting needs a server that supports ranges")
                self._check_status(r, what, (206,))
                self._check_type(r, what, binary_content)
                got_start, got_end, total = _content_range(r, what)
                if got_start != start or (end is not None and got_end != end):
                    raise FetchError(f"{what}: the server sent bytes {got_start}-{got_end} instead")
                try:
                    body = b"".join(r.iter_content(self.policy.chunk_bytes))
                except (requests.exceptions.ChunkedEncodingError, requests.ConnectionError) as exc:
                    raise _Retryable(f"range body cut off ({type(exc).__name__})") from None
                if len(body) != got_end - got_start + 1:
                    raise _Retryable(f"range body has {len(body)} bytes, expected {got_end - got_start + 1}")
                return body, total

        return self._with_retries(what, attempt)

    def get_text(self, url: str, content_ok: Callable[[str], bool] = binary_content) -> str:
        """A small text document (a GRIB ``.idx`` inventory), length-checked."""
        what = f"GET {url}"

        def attempt() -> str:
            with self.session.get(url, headers={"Accept-Encoding": "identity"}, stream=True,
                                  timeout=self.policy.timeout_s) as r:
                self._check_status(r, what, (200,))
                self._check_type(r, what, content_ok)
                try:
                    body = b"".join(r.iter_content(self.policy.chunk_bytes))
                except (requests.exceptions.ChunkedEncodingError, requests.ConnectionError) as exc:
                    raise _Retryable(f"body cut off ({type(exc).__name__})") from None
                n = _int_or_none(r.headers.get("Content-Length"))
                if n is not None and len(body) != n:
                    raise _Retryable(f"body has {len(body)} bytes, the server announced {n}")
                return body.decode("utf-8", errors="replace")

        return self._with_retries(what, attempt)

    def stats(self) -> dict:
        return {"requests": self.requests, "retries": self.retries, "waited_s": round(sum(self.waits_s), 3)}


def _int_or_none(v: str | None) -> int | None:
    return int(v) if v is not None and v.strip().isdigit() else None


def _content_range(r: requests.Response, what: str) -> tuple[int, int, int | None]:
    m = _CONTENT_RANGE_RE.match(r.headers.get("Content-Range", "").strip())
    if not m:
        raise FetchError(f"{what}: partial answer without a valid Content-Range "
                         f"({r.headers.get('Content-Range')!r}); the server does not support byte ranges")
    total = None if m.group(3) == "*" else int(m.group(3))
    return int(m.group(1)), int(m.group(2)), total
