"""The daemon's Zenoh interface as a stranger sees it: a plain Zenoh client written from
docs/zenoh.md alone (zenoh, json, cv2; nothing from robotd) decodes every key of a running
daemon, asks every queryable, and gets malformed commands refused with a reason and no effect."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import zenoh

from tests.hil.conftest import Proc

ROOT = Path(__file__).resolve().parents[2]
NUM = (int, float)
DOCUMENTED = re.compile(
    r"^(state/(pose|status|ptu|cycle)|events|camera/jpeg|plan|map/path|map/sonar"
    r"|map/(grid|features|navpoly|depth)/[A-Za-z0-9_-]+)$"
)


class Client:
    """A plain Zenoh peer on the daemon's endpoint that records every sample under robotd/<robot>/."""

    def __init__(self, port: int, robot: str) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.s = zenoh.open(conf)
        self.pre = f"robotd/{robot}/"
        self.lock = threading.Lock()
        self.samples: dict[str, list[bytes]] = defaultdict(list)
        self.alive: list[str] = []
        self.subs = [
            self.s.declare_subscriber(f"{self.pre}**", self._on),
            self.s.liveliness().declare_subscriber(
                f"{self.pre}alive", lambda x: self.alive.append(str(x.kind)), history=True
            ),
        ]
        self.pubs: dict[str, Any] = {}
        self.daemon: Proc | None = None  # for diagnostics

    def _on(self, x: zenoh.Sample) -> None:
        key = str(x.key_expr).removeprefix(self.pre)
        if key.startswith("cmd/"):
            return  # our own commands
        with self.lock:
            lst = self.samples[key]
            lst.append(x.payload.to_bytes())
            if key != "events":  # events are kept whole: tests count them
                del lst[:-20]

    def last(self, key: str) -> bytes | None:
        with self.lock:
            lst = self.samples.get(key)
            return lst[-1] if lst else None

    def json(self, key: str) -> dict[str, Any] | None:
        data = self.last(key)
        return None if data is None else json.loads(data)

    def all_json(self, key: str) -> list[dict[str, Any]]:
        with self.lock:
            return [json.loads(d) for d in self.samples.get(key, [])]

    def wait(self, pred: Callable[[], Any], timeout: float, tick: Callable[[], None] | None = None) -> Any:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            v = pred()
            if v:
                return v
            if tick is not None:
                tick()
            time.sleep(0.1)
        log = "".join(self.daemon.all[-15:]) if self.daemon is not None else ""
        raise AssertionError(f"timed out after {timeout} s; keys seen: {sorted(self.samples)}; daemon:\n{log}")

    def put(self, cmd: str, body: bytes | dict[str, Any]) -> None:
        pub = self.pubs.get(cmd)
        if pub is None:
            pub = self.pubs[cmd] = self.s.declare_publisher(f"{self.pre}cmd/{cmd}")
            end = time.monotonic() + 5
            while not pub.matching_status.matching and time.monotonic() < end:
                time.sleep(0.02)
        pub.put(body if isinstance(body, bytes) else json.dumps(body).encode())

    def get(self, suffix: str) -> list[tuple[str, bytes]]:
        out = []
        for r in self.s.get(f"{self.pre}{suffix}", timeout=3.0):
            if r.ok is not None:
                out.append((str(r.ok.key_expr), r.ok.payload.to_bytes()))
        return out

    def close(self) -> None:
        for p in self.pubs.values():
            p.undeclare()
        for sub in self.subs:
            sub.undeclare()
        self.s.close()


def write_config(tmp: Path, name: str, port: int, body: str) -> Path:
    p = tmp / f"{name}.yaml"
    p.write_text(
        f"robot: {{name: {name}, state_dir: {tmp / 'state'}, radius: 0.26}}\n"
        f'zenoh: {{listen: ["tcp/127.0.0.1:{port}"]}}\n'
        "logging: {format: json, level: info}\n" + body
    )
    return p


@pytest.fixture
def mapping_robot(tmp_path: Path, port: int) -> Iterator[tuple[Proc, Client]]:
    """`robotd sim`: Pioneer + PTU-46 + camera, mapping with edges and focus, fast publishing."""
    cfg = write_config(
        tmp_path,
        "zt",
        port,
        """
base: {kind: arcos, port: "sim://pioneer", baud: 9600, max_v: 0.4, max_omega_deg: 50}
ptu: {port: "sim://ptu", baud: 9600}
camera:
  source: sim
  hfov_deg: 60
  mount: {x: 0.1, y: 0.0, z: 0.5, tilt0_deg: 0}
  thumbnail_period: 0.3
mapping: {methods: [edges, focus], publish_period: 0.5}
sim: {world: config/worlds/office.yaml, seed: 1}
""",
    )
    daemon = Proc([sys.executable, "-m", "robotd", "sim", "--config", str(cfg)])
    client = Client(port, "zt")
    client.daemon = daemon
    try:
        yield daemon, client
    finally:
        client.close()
        daemon.terminate()


@pytest.fixture
def plain_robot(tmp_path: Path, port: int) -> Iterator[tuple[Proc, Client]]:
    """`robotd sim` without camera or mapping: only the base."""
    cfg = write_config(
        tmp_path, "zp", port, 'base: {kind: arcos, port: "sim://pioneer"}\ncamera: {source: none}\nsim: {world: null}\n'
    )
    daemon = Proc([sys.executable, "-m", "robotd", "sim", "--config", str(cfg)])
    client = Client(port, "zp")
    client.daemon = daemon
    try:
        yield daemon, client
    finally:
        client.close()
        daemon.terminate()


def check_fields(obj: dict[str, Any], spec: dict[str, Any], where: str) -> None:
    for k, typ in spec.items():
        assert k in obj, f"{where}: no '{k}' in {sorted(obj)}"
        assert (obj[k] is None and type(None) in (typ if isinstance(typ, tuple) else (typ,))) or isinstance(
            obj[k], typ
        ), f"{where}.{k} = {obj[k]!r}"


def decode_grid(payload: bytes, key: str) -> tuple[dict[str, Any], np.ndarray]:  # type: ignore[type-arg]
    head, sep, png = payload.partition(b"\n")
    assert sep, key
    meta = json.loads(head)
    check_fields(
        meta,
        {
            "schema": int,
            "encoding": str,
            "resolution": NUM,
            "origin": list,
            "width": int,
            "height": int,
            "frame": str,
            "occupied_thresh": NUM,
            "free_thresh": NUM,
        },
        key,
    )
    assert meta["schema"] == 1 and meta["encoding"] == "png" and meta["frame"] == "odom" and len(meta["origin"]) == 3
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint8 and img.shape == (meta["height"], meta["width"]), key
    assert int(img.max()) <= 254, "map_server levels: 0..254, 205 unknown"
    return meta, img


def test_every_key_decodes_from_the_docs(mapping_robot: tuple[Proc, Client], tmp_path: Path, port: int) -> None:
    daemon, c = mapping_robot
    c.wait(lambda: c.last("state/status"), 30)
    # drive by hand until the edge method has features (it needs parallax)...
    c.wait(lambda: c.last("map/features/edges"), 40, tick=lambda: c.put("vel", {"v": 0.3, "omega": 0.0}))
    c.put("stop", {})
    # ...then point the head and give a goal in auto mode for a plan
    c.wait(lambda: c.json("state/ptu") and c.json("state/ptu")["initialised"], 10)  # type: ignore[index]
    c.put("ptu", {"pan": 0.3, "tilt": -0.1})
    pose0 = c.json("state/pose")
    assert pose0 is not None
    goal = [round(pose0["x"] + 1.0, 3), round(pose0["y"], 3)]
    c.put("goal", {"x": goal[0], "y": goal[1]})
    c.put("mode", {"mode": "auto"})
    c.wait(lambda: c.last("plan"), 20)
    c.wait(lambda: abs(c.json("state/ptu")["pan"] - 0.3) < 0.01, 10)  # type: ignore[index]
    c.wait(lambda: c.last("map/grid/edges") and c.last("map/grid/focus") and c.last("camera/jpeg")
           and c.last("map/sonar"), 10)  # fmt: skip

    with c.lock:
        keys = sorted(c.samples)
    undocumented = [k for k in keys if not DOCUMENTED.match(k)]
    assert not undocumented, f"keys not in docs/zenoh.md: {undocumented}"

    # --- state/pose
    poses = c.all_json("state/pose")
    for p in poses:
        check_fields(
            p,
            {"schema": int, "t": NUM, "x": NUM, "y": NUM, "heading": NUM, "v": NUM, "omega": NUM, "frame": str},
            "state/pose",
        )
        assert p["schema"] == 1 and p["frame"] == "odom" and -math.pi <= p["heading"] <= math.pi
    ts = [p["t"] for p in poses]
    assert ts == sorted(ts) and len(set(ts)) == len(ts)
    assert math.hypot(poses[-1]["x"], poses[-1]["y"]) > 0.3, "the robot drove"
    # --- state/status
    st = c.json("state/status")
    assert st is not None
    check_fields(
        st,
        {
            "schema": int,
            "t": NUM,
            "robot": str,
            "version": str,
            "mode": str,
            "links": dict,
            "battery_v": NUM,
            "motors_enabled": bool,
            "stalled": bool,
            "estop": bool,
            "sonar": list,
            "commanded": dict,
            "veto": str,
            "paused": str,
            "goal": (list, type(None)),
            "cycle": dict,
            "uptime_s": NUM,
        },
        "state/status",
    )
    assert st["robot"] == "zt" and st["mode"] in ("idle", "manual", "auto", "explore")
    assert st["links"]["base"] == "ready" and st["links"]["ptu"] == "ready" and st["links"]["camera"] == "ok"
    assert len(st["sonar"]) == 16 and all(r is None or isinstance(r, NUM) for r in st["sonar"])
    check_fields(st["commanded"], {"v": NUM, "omega": NUM}, "status.commanded")
    assert st["goal"] == goal
    for k in ("period_ms", "compute_ms"):
        check_fields(st["cycle"][k], {"p50": NUM, "p99": NUM, "max": NUM, "n": int}, f"status.cycle.{k}")
    assert 80 < st["cycle"]["period_ms"]["p50"] < 120 and isinstance(st["cycle"]["count"], int)
    # --- state/ptu
    ptu = c.json("state/ptu")
    assert ptu is not None
    check_fields(
        ptu,
        {
            "schema": int,
            "t": NUM,
            "pan": NUM,
            "tilt": NUM,
            "moving": bool,
            "link": str,
            "initialised": bool,
            "limits": dict,
        },
        "state/ptu",
    )
    assert ptu["target"] is None or len(ptu["target"]) == 2
    assert ptu["limits"]["pan"][0] < 0.3 < ptu["limits"]["pan"][1] and abs(ptu["tilt"] + 0.1) < 0.01
    # --- state/cycle
    cyc = c.json("state/cycle")
    assert cyc is not None
    check_fields(cyc, {"schema": int, "t": NUM, "cycle": int, "timings_ms": dict}, "state/cycle")
    assert "look" in cyc["timings_ms"] and all(isinstance(v, NUM) for v in cyc["timings_ms"].values())
    # --- events
    evs = c.all_json("events")
    for e in evs:
        check_fields(e, {"schema": int, "t": NUM, "wall": NUM, "kind": str}, "events")
        assert abs(e["wall"] - time.time()) < 120
    kinds = {e["kind"] for e in evs}
    assert {"mode", "goal"} <= kinds, kinds
    assert any(e["kind"] == "mode" and e["to"] == "auto" for e in evs)
    # --- camera/jpeg
    cfg = json.loads(c.get("config")[0][1])
    jpg = c.last("camera/jpeg")
    assert jpg is not None and jpg[:2] == b"\xff\xd8"
    img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (240, cfg["camera"]["thumbnail_width"], 3)
    assert img.std() > 5, "a rendered scene, not a flat frame"
    # --- map/grid/<method>
    known = 0
    for m in ("edges", "focus"):
        data = c.last(f"map/grid/{m}")
        assert data is not None
        _, grid = decode_grid(data, f"map/grid/{m}")
        known += int(np.count_nonzero(grid != 205))
    assert known > 0, "some cells are known"
    # --- map/sonar: the Pioneer's sonar grid, same encoding
    data = c.last("map/sonar")
    assert data is not None
    meta, sonar = decode_grid(data, "map/sonar")
    assert meta["resolution"] == 0.05 and sonar.shape == (240, 240)
    assert np.count_nonzero(sonar < 205) > 0, "the sonar saw free floor"
    # --- map/features/<method>
    feats = c.json("map/features/edges")
    assert feats is not None and feats["schema"] == 1 and feats["frame"] == "odom" and feats["features"]
    for f in feats["features"]:
        check_fields(f, {"x": NUM, "y": NUM, "cov": list, "confidence": NUM, "seen": int}, "feature")
        cov = np.array(f["cov"], float)
        assert cov.shape == (2, 2) and np.allclose(cov, cov.T, atol=1e-9) and np.linalg.eigvalsh(cov).min() >= 0
        assert 0 <= f["confidence"] <= 1 and f["seen"] >= 1
    # --- plan
    plan = c.json("plan")
    assert plan is not None
    check_fields(
        plan,
        {"schema": int, "frame": str, "reached": bool, "reason": str, "goal": list, "path": list, "info": dict},
        "plan",
    )
    assert plan["goal"] == goal and all(len(p) == 2 for p in plan["path"])
    assert plan["target"] is None or len(plan["target"]) == 2
    # --- queryables
    (key, data), *_ = c.get("status")
    q = json.loads(data)
    assert key == "robotd/zt/status" and q["robot"] == "zt" and q["schema"] == 1 and q["t"] >= st["t"] - 1
    assert cfg["robot"]["name"] == "zt" and cfg["mapping"]["methods"] == ["edges", "focus"]
    ver = json.loads(c.get("version")[0][1])
    assert ver == {"schema": 1, "version": q["version"]}
    # the latest features and plan answer a query: a client that subscribes late still gets them
    (key, data), *_ = c.get("map/features/edges")
    assert key == "robotd/zt/map/features/edges" and json.loads(data)["features"]
    (key, data), *_ = c.get("plan")
    assert key == "robotd/zt/plan" and json.loads(data)["goal"] == goal

    # --- robotd map save from outside
    out = tmp_path / "map"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "robotd",
            "map",
            "save",
            "--robot",
            "zt",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=30,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["features"] > 0 and res["grid"] in ("map/grid", "map/grid/edges", "map/grid/focus")
    png = cv2.imread(str(out / "map.png"))
    pgm = cv2.imread(str(out / "map.pgm"), cv2.IMREAD_UNCHANGED)
    assert png is not None and png.shape[2] == 3 and pgm is not None and pgm.ndim == 2
    assert "negate: 0" in (out / "map.yaml").read_text()
    doc = json.loads((out / "map.json").read_text())
    assert doc["plan"] is not None and doc["pose"] is not None

    grid_answers = c.get("map/grid")
    path_answers = c.get("map/path")
    for data in [c.last("map/path"), *(d for _, d in path_answers)]:
        if data is not None:  # served once the daemon records its path (docs/zenoh.md: pending)
            path = json.loads(data)
            assert path["schema"] == 1 and path["frame"] == "odom" and len(path["points"]) >= 2
            assert all(len(p) == 4 and all(isinstance(v, NUM) for v in p) for p in path["points"])

    # --- shutdown: last status says stopped, an event, the token goes
    assert daemon.terminate() == 0
    c.wait(lambda: c.json("state/status")["mode"] == "stopped", 5)  # type: ignore[index]
    c.wait(lambda: "SampleKind.DELETE" in c.alive, 5)
    assert c.all_json("events")[-1]["kind"] == "stopped"

    assert grid_answers, "map/grid queryable did not answer"
    decode_grid(grid_answers[0][1], "map/grid (queryable)")


# Refusals of one command are reported at most once a second (repeats counted in `suppressed`),
# so each round has one malformed command per name and rounds are 1.2 s apart.
ROUNDS: list[list[tuple[str, bytes, str]]] = [
    [
        ("vel", b"not json", r"not JSON"),
        ("mode", b'{"mode": "fly"}', "'mode' must be one of"),
        ("goal", b'{"x": 1.0}', "missing 'y'"),
        ("ptu", b'{"pan": 0.1, "tilt": 0.0}', "no pan-tilt unit"),
        ("motors", b'{"enable": "yes"}', "'enable' must be true or false"),
        ("stop", b'{"now": true}', r"unknown field\(s\): now"),
        ("dance", b"{}", "unknown command"),
    ],
    [
        ("vel", b'{"v": NaN}', "'v' must be a finite number"),
        ("mode", b'{"mode": "auto"}', r"needs a goal|needs a camera"),  # no goal, no camera here
        ("goal", b'{"x": 1e9, "y": 0}', "farther than 1 km"),
    ],
]
BURST = [  # right after round 0: refused silently, counted in round 1's vel event
    b"[0.3, 0.0]",
    b'{"v": "fast"}',
    b'{"v": 0.3, "turbo": true}',
    b'{"schema": 2, "v": 0.3}',
    b'{"v": 0.3, "pad": "' + b"x" * 5000 + b'"}',
]


def test_malformed_commands_refused_without_effect(plain_robot: tuple[Proc, Client], tmp_path: Path, port: int) -> None:
    _, c = plain_robot
    c.wait(lambda: c.last("state/status") and c.last("state/pose"), 30)
    c.wait(lambda: len(c.all_json("state/pose")) >= 5, 5)
    before = c.json("state/pose")
    assert before is not None

    def new_events(n: int) -> list[dict[str, Any]]:
        return c.all_json("events")[n:]

    for i, rnd in enumerate(ROUNDS):
        n = len(c.all_json("events"))
        for cmd, payload, _ in rnd:
            c.put(cmd, payload)
        if i == 0:
            for payload in BURST:
                c.put("vel", payload)
        evs = c.wait(lambda: new_events(n) if len(new_events(n)) >= len(rnd) else None, 10)  # noqa: B023
        time.sleep(0.2)
        evs = new_events(n)
        assert all(e["kind"] == "command_refused" for e in evs), evs
        got = [(e["command"], e["reason"]) for e in evs]
        assert len(got) == len(rnd), f"one refusal per command: {got}"
        for cmd, _, reason in rnd:
            assert any(g[0] == cmd and re.search(reason, g[1]) for g in got), f"cmd/{cmd}: no {reason!r} in {got}"
        if i == 1:
            (vel,) = [e for e in evs if e["command"] == "vel"]
            assert vel["suppressed"] == len(BURST), vel
        time.sleep(1.2)

    st, after = c.json("state/status"), c.json("state/pose")
    assert st is not None and after is not None
    assert st["mode"] == "idle" and st["goal"] is None and st["commanded"] == {"v": 0.0, "omega": 0.0}
    assert st["motors_enabled"] is True
    assert math.hypot(after["x"] - before["x"], after["y"] - before["y"]) < 1e-3 and after["v"] == 0.0

    # the same channel still works: a valid command takes effect
    c.put("goal", {"x": 1.0, "y": 2.0})
    c.wait(lambda: c.json("state/status")["goal"] == [1.0, 2.0], 5)  # type: ignore[index]

    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "robotd",
            "map",
            "save",
            "--robot",
            "zp",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--out",
            str(tmp_path / "m"),
            "--wait",
            "1",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=30,
    )
    assert r.returncode == 1 and "has no map yet" in r.stderr, r.stderr
