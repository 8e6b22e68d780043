"""Client side of the queryables (``{prefix}/planner/plan``, ``.../select``, ``.../status``).

A :class:`Requester` is a Zenoh querier on one key: :meth:`Requester.ask` sends the encoded
request as the query payload and decodes the first reply as the expected reply type. A
session that has just been opened does not know the queryables yet: :meth:`Requester.ask`
first waits (up to its timeout) until the querier matches one, instead of sending a query
that nobody receives. A Zenoh error reply (the queryable could not decode the request), no
queryable, and no reply in time raise :class:`QueryError` naming the key::

    with zenoh.open(zenoh_config(section)) as session:
        reply = query(session, Keys("lfd").planner_plan(), request, PlanReply, timeout_s=5)
"""

from __future__ import annotations

import time
from typing import Generic, TypeVar

import zenoh

from runtime.bus.messages import Message, MessageError, decode, encode

M = TypeVar("M", bound=Message)
_POLL_S = 0.005


class QueryError(RuntimeError):
    """A query that got no usable reply: no queryable, a timeout, an error reply."""


class Requester(Generic[M]):
    """Repeated queries on one key, decoded as ``reply_type`` (a Zenoh querier underneath).

    Parameters
    ----------
    session : zenoh.Session
    key : str
        The queryable's key expression.
    reply_type : Message class
    timeout_s : float
        Longest wait for a queryable to match, then for the reply (each).
    """

    def __init__(
        self, session: zenoh.Session, key: str, reply_type: type[M], timeout_s: float = 5.0
    ) -> None:
        self.key = key
        self.reply_type = reply_type
        self.timeout_s = float(timeout_s)
        self._querier = session.declare_querier(key, timeout=self.timeout_s)

    def matched(self) -> bool:
        """A queryable on the key is known to this session."""
        status = self._querier.matching_status
        return bool(getattr(status, "matching", status))

    def wait_matched(self, timeout_s: float | None = None) -> None:
        """Wait until a queryable matches; QueryError when none does in time."""
        limit = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + limit
        while not self.matched():
            if time.monotonic() > deadline:
                raise QueryError(
                    f"{self.key}: no queryable within {limit:g} s (is the node running, on "
                    "this prefix and reachable from this Zenoh endpoint?)"
                )
            time.sleep(_POLL_S)

    def ask(self, request: Message | None) -> M:
        """Send ``request`` (None: no payload) and return the decoded reply.

        Raises
        ------
        QueryError
            No queryable, no reply within the timeout, an error reply, or a reply that does
            not decode as ``reply_type`` (the message says which).
        """
        self.wait_matched()
        payload = encode(request) if request is not None else None
        for reply in self._querier.get(payload=payload):
            if reply.ok is None:
                text = reply.err.payload.to_bytes().decode("utf-8", errors="replace")
                raise QueryError(f"{self.key}: error reply: {text}")
            try:
                return decode(reply.ok.payload.to_bytes(), self.reply_type)
            except MessageError as exc:
                raise QueryError(
                    f"{self.key}: reply is not a {self.reply_type.__name__}: {exc}"
                ) from None
        raise QueryError(f"{self.key}: no reply within {self.timeout_s:g} s")

    def close(self) -> None:
        """Undeclare the querier."""
        self._querier.undeclare()


def query(
    session: zenoh.Session,
    key: str,
    request: Message | None,
    reply_type: type[M],
    timeout_s: float = 5.0,
) -> M:
    """One query: ``Requester(session, key, reply_type, timeout_s).ask(request)``."""
    requester = Requester(session, key, reply_type, timeout_s)
    try:
        return requester.ask(request)
    finally:
        requester.close()
