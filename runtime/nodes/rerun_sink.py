"""Where the Rerun items of :mod:`runtime.nodes.rerun_core` go: recording streams, the default
blueprint, and the environment of every Rerun process the project starts.

- :func:`open_stream` makes a :class:`rerun.RecordingStream` that writes an ``.rrd`` file
  (headless, the default) and/or streams to a live viewer over gRPC
  (``rerun+http://127.0.0.1:9876/proxy``, what ``rerun`` listens on by default), with
  :func:`default_blueprint` as its default layout.
- :func:`send` sends a batch of items: ``log(static=True)`` for :class:`Static`, one
  ``send_columns`` per :class:`Columns`, ``set_time`` + ``log`` for :class:`Row`.
- :func:`rerun_env` is the environment of a ``rerun`` subprocess (the web viewer, ``rerun
  rrd``) with Rerun's analytics **off**. rerun-sdk 0.41 has no environment variable that turns
  them off (only ``FORCE_RERUN_ANALYTICS`` that forces them on); the documented setting is
  ``rerun analytics disable``, which writes ``analytics_enabled = false`` to
  ``$XDG_CONFIG_HOME/rerun/analytics.json``. Rather than change the user's own
  configuration, the subprocess gets ``XDG_CONFIG_HOME`` pointing at a project-owned folder
  holding that file (:func:`analytics_off_config_home`). The SDK inside our own processes
  only writes files or streams over gRPC and starts no analytics
  (``tests/unit/test_rerun_core.py`` checks that a fresh ``HOME`` stays empty).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import tempfile
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from runtime.nodes.rerun_core import TIMELINE, Columns, Item, Row, Static

DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
"""The gRPC address of a ``rerun`` viewer started with its defaults on this machine."""


def default_blueprint() -> rrb.Blueprint:
    """The default layout: the 3-D scene beside the time series and the event log."""
    scene = rrb.Spatial3DView(
        name="instruments",
        origin="/",
        contents=[
            "+ /scene/**",
            "+ /master/**",
            "+ /slave/**",
            "+ /interpolator/**",
            "+ /planner/**",
            "+ /model/**",
            "+ /demonstrations/**",
        ],
    )
    series = rrb.Vertical(
        # Entity filters only know a trailing /** (no * inside a path): the only scalars
        # under /slave are the tracking errors; /stats holds every node's statistics.
        rrb.TimeSeriesView(name="tracking error (mm)", origin="/slave", contents="+ /slave/**"),
        rrb.TimeSeriesView(name="node statistics", origin="/stats", contents="+ /stats/**"),
        rrb.TextLogView(name="events", contents="+ /**"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(scene, series, column_shares=[3, 2]),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )


def open_stream(
    application_id: str,
    *,
    path: str | Path | None = None,
    connect: str | None = None,
    recording_id: str | None = None,
    blueprint: rrb.Blueprint | None = None,
) -> rr.RecordingStream:
    """A recording stream writing ``path`` (``.rrd``) and/or streaming to ``connect``.

    Parameters
    ----------
    application_id : str
        Rerun's application id (the viewer groups recordings by it).
    path : path or None
        The ``.rrd`` file (its folder is created).
    connect : str or None
        gRPC URL of a viewer (``rerun+http://HOST:PORT/proxy``).
    recording_id : str or None
        Rerun's recording id; default a fresh one.
    blueprint : Blueprint or None
        The default layout; default :func:`default_blueprint`.
    """
    if path is None and connect is None:
        raise ValueError("open_stream: give a file path, a viewer address, or both")
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    sinks: list[rr.FileSink | rr.GrpcSink] = []
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(path)))
    if connect is not None:
        sinks.append(rr.GrpcSink(connect))
    rec.set_sinks(*sinks, default_blueprint=blueprint or default_blueprint())
    return rec


def send(rec: rr.RecordingStream, items: Iterable[Item]) -> int:
    """Send ``items`` on ``rec``; return the number of rows sent."""
    rows = 0
    for item in items:
        if isinstance(item, Columns):
            rec.send_columns(
                item.entity,
                indexes=[rr.TimeColumn(TIMELINE, duration=item.times)],
                columns=item.columns,
            )
            rows += item.n_rows
        elif isinstance(item, Row):
            rec.set_time(TIMELINE, duration=item.time)
            rec.log(item.entity, item.archetype)
            rows += 1
        elif isinstance(item, Static):
            rec.log(item.entity, item.archetype, static=True)
            rows += 1
        else:
            raise TypeError(f"send: not a Rerun item: {type(item).__name__}")
    return rows


def analytics_off_config_home() -> Path:
    """A project-owned ``XDG_CONFIG_HOME`` whose ``rerun/analytics.json`` disables analytics
    (the file ``rerun analytics disable`` writes; its data folder is kept beside it)."""
    home = Path(tempfile.gettempdir()) / f"lfd-rerun-config-{os.getuid()}"
    config = home / "rerun" / "analytics.json"
    try:
        current = json.loads(config.read_text())
    except (OSError, ValueError):
        current = {}
    if current.get("analytics_enabled") is not False or "data_dir_path" not in current:
        config.parent.mkdir(parents=True, exist_ok=True)
        body = {
            "analytics_enabled": False,
            "analytics_id": uuid.uuid4().hex,
            "metadata": {},
            "config_file_path": str(config),
            "data_dir_path": str(home / "rerun-data"),
        }
        tmp = config.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(body, indent=2))
        tmp.replace(config)
    return home


def rerun_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a ``rerun`` subprocess: ``base`` (default ``os.environ``) with
    Rerun's analytics off (see the module docstring)."""
    env = dict(os.environ if base is None else base)
    env.pop("FORCE_RERUN_ANALYTICS", None)
    env["XDG_CONFIG_HOME"] = str(analytics_off_config_home())
    return env


def rerun_command() -> list[str]:
    """The command line of the ``rerun`` binary that ships with rerun-sdk (the binary itself,
    not the ``python -m rerun_cli`` wrapper, so that a signal reaches the viewer)."""
    import rerun_cli

    binary = Path(rerun_cli.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    if not binary.is_file():
        raise FileNotFoundError(f"the rerun binary of rerun-sdk is missing: {binary}")
    return [str(binary)]


def serve_web(
    rrd: str | Path, *, web_port: int = 9090, grpc_port: int = 9876, log: Any = None
) -> subprocess.Popen[bytes]:
    """Serve ``rrd`` to browsers with Rerun's web viewer, listening on 127.0.0.1 only.

    Rerun binds every interface by default (``--bind 0.0.0.0``); here both the web server
    (``web_port``) and its gRPC server (``grpc_port``) are bound to loopback. The viewer is
    at :func:`web_url`. Returns the ``rerun`` process (the caller stops it).
    """
    cmd = [
        *rerun_command(),
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
        str(rrd),
    ]
    out = log if log is not None else subprocess.DEVNULL
    return subprocess.Popen(
        cmd, env=rerun_env(), stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
    )


def web_url(web_port: int, grpc_port: int) -> str:
    """The address of the web viewer of :func:`serve_web`, connected to its gRPC server."""
    proxy = f"rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
    return f"http://127.0.0.1:{web_port}/?url={proxy}"


_CHUNK_LINE = re.compile(r"with (\d+) rows \(.*?\) - (\S+) - data columns: \[(.*)\]")


def rrd_rows(path: str | Path, timeout_s: float = 60.0) -> dict[str, dict[str, int]]:
    """Rows per entity and component of an ``.rrd`` file, read with Rerun's own
    ``rerun rrd print`` (static rows included).

    Returns
    -------
    dict
        ``{entity path: {"Points3D:positions": rows, ...}}``.

    Raises
    ------
    RuntimeError
        When ``rerun rrd print`` fails (the message has its error output).
    """
    done = subprocess.run(
        [*rerun_command(), "rrd", "print", str(path)],
        env=rerun_env(),
        capture_output=True,
        text=True,
        timeout=timeout_s,
        stdin=subprocess.DEVNULL,
    )
    if done.returncode != 0:
        raise RuntimeError(f"rerun rrd print {path}: exit {done.returncode}: {done.stderr[-2000:]}")
    out: dict[str, dict[str, int]] = {}
    for line in done.stdout.splitlines():
        m = _CHUNK_LINE.search(line)
        if m is None:
            continue
        rows, entity, columns = int(m[1]), m[2], m[3].split()
        per = out.setdefault(entity, {})
        for column in columns:
            per[column] = per.get(column, 0) + rows
    return out
