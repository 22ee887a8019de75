"""Zenoh as an edge adapter: one session, publishers declared once, commands handed to the loop.

Threading rules (see notes/stack.md): Zenoh callbacks run on Zenoh threads and only copy bytes
into a bounded queue, waking the loop at most once per batch; blocking calls (`zenoh.open`,
`close`) run in worker threads; small state puts from the loop use CongestionControl.DROP and
never block; big payloads (maps, images) are encoded and put by a worker thread that keeps only
the latest payload per key.
"""

from __future__ import annotations

import asyncio
import collections
import json
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from robotd.config import ZenohConfig
from robotd.logs import get_logger

CommandHandler = Callable[[str, bytes], None]  # (key suffix after robotd/<robot>/, payload)
COMMAND_QUEUE = 256  # commands waiting for the loop; beyond this a flood is dropped and counted
# [s] commands are handed to the loop at most this often: a flood then costs the loop a few
# hundred wake-ups per second, not one per command. A lone command is handed over at once.
COMMAND_BATCH = 0.005


def zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """A zenoh.Config from robotd's config: native file first, then our explicit settings."""
    conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("transport/link/tx/lease", json.dumps(int(cfg.lease * 1000)))
    return conf


def dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class HeavyPublisher(threading.Thread):
    """Encodes and puts big payloads off the loop thread, keeping only the newest per key."""

    def __init__(self, session: zenoh.Session) -> None:
        super().__init__(name="robotd-heavy-pub", daemon=True)
        self._session = session
        self._pending: dict[str, Callable[[], bytes | None]] = {}
        self._cv = threading.Condition()
        self._stopping = False
        self.sent = 0
        self.errors = 0
        self.last_error = ""

    def submit(self, key: str, produce: Callable[[], bytes | None]) -> None:
        with self._cv:
            self._pending[key] = produce  # replaces an older one not sent yet
            self._cv.notify()

    def run(self) -> None:
        while True:
            with self._cv:
                while not self._pending and not self._stopping:
                    self._cv.wait()
                if self._stopping:
                    return
                key, produce = next(iter(self._pending.items()))
                del self._pending[key]
            try:
                payload = produce()
                if payload is not None:
                    self._session.put(key, payload, congestion_control=zenoh.CongestionControl.DROP)
                    self.sent += 1
            except Exception as exc:  # an encoder bug must not kill publishing
                self.errors += 1
                self.last_error = f"{key}: {exc!r}"

    def stop(self) -> None:
        with self._cv:
            self._stopping = True
            self._cv.notify()
        self.join(timeout=2.0)


class Bus:
    """robotd's Zenoh presence under `robotd/<robot>/`."""

    def __init__(self, cfg: ZenohConfig, robot: str) -> None:
        self.cfg = cfg
        self.prefix = f"robotd/{robot}"
        self.session: zenoh.Session | None = None
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._decls: list[Any] = []
        self._snapshots: dict[str, bytes] = {}
        self._snap_lock = threading.Lock()
        self._queue: collections.deque[tuple[str, bytes]] = collections.deque()
        self._qlock = threading.Lock()
        self._wake_pending = False
        self._stop_queued = False
        self._last_drain = -1.0  # loop time
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handler: CommandHandler | None = None
        self._heavy: HeavyPublisher | None = None
        self.commands_dropped = 0
        self.commands_received = 0
        self.handler_errors = 0

    def key(self, suffix: str) -> str:
        return f"{self.prefix}/{suffix}"

    async def open(self, on_command: CommandHandler) -> None:
        self._loop = asyncio.get_running_loop()
        self._handler = on_command
        self.session = await asyncio.to_thread(zenoh.open, zenoh_config(self.cfg))
        s = self.session
        self._decls.append(s.declare_subscriber(self.key("cmd/**"), self._on_sample))
        self._decls.append(s.liveliness().declare_token(self.key("alive")))
        self._heavy = HeavyPublisher(s)
        self._heavy.start()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Zenoh thread: copy, enqueue, wake the loop once per batch. Nothing else.
        key = str(sample.key_expr)[len(self.prefix) + 1 :]
        payload = sample.payload.to_bytes()
        with self._qlock:
            # Full: the flood is dropped, but a stop always gets through (one, however many are sent).
            if len(self._queue) >= COMMAND_QUEUE and (key != "cmd/stop" or self._stop_queued):
                self.commands_dropped += 1
                return
            if key == "cmd/stop":
                self._stop_queued = True
            self._queue.append((key, payload))
            if self._wake_pending:
                return
            self._wake_pending = True
        loop = self._loop
        if loop is not None:
            try:
                loop.call_soon_threadsafe(self._schedule_drain)
            except RuntimeError:
                pass  # loop closed during shutdown

    def _schedule_drain(self) -> None:
        assert self._loop is not None
        wait = self._last_drain + COMMAND_BATCH - self._loop.time()
        if wait > 0:
            self._loop.call_later(wait, self._drain)
        else:
            self._drain()

    def _drain(self) -> None:
        if self._loop is not None:
            self._last_drain = self._loop.time()
        with self._qlock:
            batch = list(self._queue)
            self._queue.clear()
            self._wake_pending = False
            self._stop_queued = False
        for key, payload in batch:
            self.commands_received += 1
            if self._handler is not None:
                try:
                    self._handler(key, payload)
                except Exception as exc:  # one bad command must not lose the rest of the batch
                    self.handler_errors += 1
                    if self.handler_errors == 1 or self.handler_errors % 1000 == 0:
                        get_logger("bus").error(
                            "command_handler_failed", key=key, error=repr(exc)[:200], count=self.handler_errors
                        )

    def publisher(self, suffix: str) -> zenoh.Publisher:
        pub = self._pubs.get(suffix)
        if pub is None:
            assert self.session is not None, "bus not open"
            pub = self.session.declare_publisher(self.key(suffix), congestion_control=zenoh.CongestionControl.DROP)
            self._pubs[suffix] = pub
        return pub

    def put(self, suffix: str, payload: bytes) -> None:
        """Publish a small payload now (loop thread; never blocks)."""
        if self.session is None:
            return
        self.publisher(suffix).put(payload)

    def put_json(self, suffix: str, obj: Any, kept: bool = False) -> None:
        """Publish `obj`; `kept`: also the snapshot a `serve(suffix)` queryable answers with."""
        data = dumps(obj)
        if kept:
            self.set_snapshot(suffix, data)
        self.put(suffix, data)

    def put_heavy(self, suffix: str, produce: Callable[[], bytes | None]) -> None:
        """Encode and publish off the loop thread; an older unsent payload for `suffix` is dropped."""
        if self._heavy is not None:
            self._heavy.submit(self.key(suffix), produce)

    def serve(self, suffix: str, initial: bytes | None = None) -> None:
        """Answer queries on `suffix` with the latest snapshot set by `set_snapshot`."""
        assert self.session is not None, "bus not open"
        if initial is not None:
            self.set_snapshot(suffix, initial)
        full = self.key(suffix)

        def reply(query: zenoh.Query) -> None:
            with self._snap_lock:
                data = self._snapshots.get(suffix)
            if data is not None:
                query.reply(full, data)
            query.drop()

        self._decls.append(self.session.declare_queryable(full, reply))

    def set_snapshot(self, suffix: str, data: bytes) -> None:
        with self._snap_lock:
            self._snapshots[suffix] = data

    @property
    def heavy_stats(self) -> dict[str, Any]:
        h = self._heavy
        return {"sent": h.sent, "errors": h.errors, "last_error": h.last_error} if h else {}

    async def close(self) -> None:
        if self._heavy is not None:
            await asyncio.to_thread(self._heavy.stop)
            self._heavy = None
        s, self.session = self.session, None
        if s is None:
            return

        def _close() -> None:
            for d in self._decls:
                try:
                    d.undeclare()
                except Exception:
                    pass
            for p in self._pubs.values():
                try:
                    p.undeclare()
                except Exception:
                    pass
            s.close()

        await asyncio.to_thread(_close)
        self._decls.clear()
        self._pubs.clear()
