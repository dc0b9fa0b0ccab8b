"""Start ``aril serve``: open the session directory, seed it, bind, and run uvicorn."""

from __future__ import annotations

import argparse
import ipaddress
import logging
import secrets
import socket
import sys
import time
from pathlib import Path

import uvicorn

from aril.data.demos import DemoDataset
from aril.serve import core
from aril.serve.app import LOOPBACK_NAMES, MAX_MESSAGE_BYTES, Hub, create_app
from aril.serve.session import Session, training_set
from aril.serve.store import SessionDir
from aril.serve.teleop import make_teleop
from aril.settings import Gate

log = logging.getLogger("aril.serve")


def setup_logging() -> None:
    """One line per event on stderr, ``aril serve: ...``."""
    root = logging.getLogger("aril.serve")
    if not root.handlers:
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter("aril serve: %(message)s"))
        root.addHandler(h)
    root.setLevel(logging.INFO)
    root.propagate = False


def prepare(store: SessionDir, model: str | None, demos: str | None, overrides: list[str]) -> None:
    """Give a new session its dataset and first model (a resumed one keeps its own).

    Raises:
        ValueError: a new session without ``--model`` or ``--demos``, or files of another
            task (the messages name the file).
    """
    if store.has_model():
        if model or demos:
            log.info(
                "resuming %s: it keeps its own model and data; --model/--demos ignored", store.path
            )
        return
    task = store.task
    ds = store.load_dataset()
    if demos and not ds.trajectories:
        base = DemoDataset.load(demos, task=task)
        ds = DemoDataset(task, list(base.trajectories), {"serve": {"demos_from": str(demos)}})
    if model:
        bundle = core.load_bundle(Path(model), task)
        if not ds.trajectories:
            log.info("no --demos: retraining will learn from this session's demonstrations only")
    elif ds.trajectories:
        log.info("training the first model on %d demonstrations", len(ds))
        bundle = core.retrain(training_set(ds), core.train_config(task, overrides))
    else:
        raise ValueError(f"{store.path}: a new session needs --model DIR or --demos FILE")
    store.save_dataset(ds)
    core.bundle_info(bundle)["serve"] = {"version": 1, "demos": len(ds)}
    core.save_bundle(bundle, store.model_path)


def _check_sources(session: Path, model: str | None, demos: str | None) -> None:
    """Refuse bad ``--model`` / ``--demos`` before a new session directory is made."""
    if model and not Path(model).is_dir():
        raise FileNotFoundError(f"{model}: no such model bundle directory")
    if demos and not Path(demos).is_file():
        raise FileNotFoundError(f"{demos}: no such dataset file")
    fresh = not session.exists() or (session.is_dir() and not any(session.iterdir()))
    if fresh and not (model or demos):  # (a foreign directory is refused by SessionDir.open)
        raise ValueError(f"{session}: a new session needs --model DIR or --demos FILE")


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host:port`` (port 0: a free one).

    Raises:
        ValueError: the address cannot be bound (in use, not this machine's).
    """
    try:
        family = socket.AF_INET6 if ipaddress.ip_address(host).version == 6 else socket.AF_INET
    except ValueError:
        family = socket.AF_INET  # a host name
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise ValueError(f"cannot listen on {host}:{port} ({e.strerror or e})") from None
    sock.listen(64)
    return sock


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args: argparse.Namespace, gate: Gate) -> int:
    """``aril serve``: serve the page until interrupted, with the monitor of ``gate``
    (:func:`aril.cli.serve.serve_gate` reads it from the flags).

    Off loopback the page and its websocket need a token, made here and printed in the URL.
    """
    setup_logging()
    session_path = Path(args.session or f"aril-session-{time.strftime('%Y%m%d-%H%M%S')}")
    _check_sources(session_path, args.model, args.demos)
    store = SessionDir.open(session_path, args.task)
    try:
        log.info("%s session %s", "created" if store.created else "resuming", store.path)
        prepare(store, args.model, args.demos, args.overrides)
        sock = bind(args.host, args.port)
        hub = Hub()
        teleop = make_teleop(args.expert, args.task)
        session = Session(
            store,
            gate,
            teleop,
            calib_demos=args.calib_demos,
            rate=args.rate,
            mu=args.mu,
            pause=args.pause,
            seed=args.seed,
            publish=hub.publish,
            publish_frame=hub.publish_frame,
            wants_frames=hub.watching,
        )
        session.start()
        host, port = sock.getsockname()[:2]
        loopback = _is_loopback(args.host)
        # Beyond loopback any Host name must be accepted, so a page elsewhere whose name is
        # made to resolve here (DNS rebinding) would be same-origin with the server: only a
        # secret in the URL, which such a page cannot know, tells the person's page apart.
        allowed = LOOPBACK_NAMES if loopback else ["*"]
        token = None if loopback else secrets.token_urlsafe(24)
        if not loopback:
            log.warning(
                "listening on %s: anyone who can reach it and has the token in the URL below "
                "can drive the robot",
                args.host,
            )
        shown = f"[{host}]" if ":" in host else host
        url = f"http://{shown}:{port}/" + (f"?token={token}" if token else "")

        def ready() -> None:
            log.info(
                "serving %s on %s (task %s; gate %s; teleop %s; %d demonstrations; model v%d)",
                store.path,
                url,
                args.task,
                core.describe_gate(gate, args.calib_demos),
                teleop.name,
                len(session.dataset),
                session.hello()["model"]["version"],
            )

        app = create_app(session, hub, allowed_hosts=allowed, on_ready=ready, token=token)
        config = uvicorn.Config(
            app,
            log_level="warning",
            access_log=False,
            ws_max_size=MAX_MESSAGE_BYTES,
            timeout_graceful_shutdown=2,
        )
        server = uvicorn.Server(config)
        server.run(sockets=[sock])
    finally:
        store.close()
    return 0


__all__ = ["bind", "prepare", "run", "setup_logging"]
