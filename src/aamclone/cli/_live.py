"""``aamclone live``: a local web page that clones a webcam (or a video) live onto targets."""

from __future__ import annotations

import argparse
import os
import socket
import sys
from pathlib import Path

from ..errors import AamcloneError
from ._common import add_mapping_options, clone_settings, load_or_build, load_targets

#: The environment variable a fixed token can come from (an OBS scene keeps its URL).
TOKEN_ENV = "AAMCLONE_LIVE_TOKEN"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "live",
        help="clone a webcam live in a browser page, as MJPEG streams or a virtual camera",
        description=(
            "Serve a page at http://HOST:PORT/ that takes the browser's webcam, clones it onto "
            "every target and shows the clones with live controls (method, gains, head motion, "
            "clamp, targets, recording). Without --source-model the page calibrates a new "
            "face in about 13 s (the model is cached for next time). With --source a video or "
            "camera on this machine drives the clones instead; /mjpeg/NAME streams each "
            "target (NAME: the target file's stem) for OBS or a browser."
        ),
    )
    p.add_argument("--target", action="append", required=True, metavar="T",
                   help="target .aam, video, photo folder or one photo (repeat for several)")
    p.add_argument("--source", help="a video or camera index on this machine that drives the "
                   "clones (default: the page's webcam)")
    p.add_argument("--source-model", help="the source person's .aam (default: calibrate, or "
                   "the model cached by the last calibration)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (8000)")
    p.add_argument("--token", default=os.environ.get(TOKEN_ENV),
                   help="the token every page, stream and API request needs (default: "
                   f"${TOKEN_ENV}, else a new random one each start); the URL printed has it")
    p.add_argument("--no-token", action="store_true",
                   help="serve without a token (only with a loopback --host)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="another name the server is reached by, in the Host header (a "
                   "wildcard --host allows this machine's own names and addresses already)")
    p.add_argument("--max-clients", type=int, default=8, help="pages at once (8)")
    p.add_argument("--max-fps", type=float, default=30.0,
                   help="frames a second each page may send (30)")
    p.add_argument("--record-dir", default=".", help="where the page's recordings go (.)")
    p.add_argument("--cache", help="folder of the calibrated model (default ~/.cache/aamclone)")
    p.add_argument("--recalibrate", action="store_true",
                   help="ignore the cached calibration: the page calibrates again")
    p.add_argument("--vcam", action="store_true",
                   help="also send one target to a virtual camera (needs pyvirtualcam)")
    p.add_argument("--vcam-size", default="1280x720", help="virtual camera size (1280x720)")
    p.add_argument("--vcam-target", help="the target it shows (default: the first)")
    p.add_argument("--vcam-fps", type=float, default=30.0, help="its frame rate (30)")
    p.add_argument("--vcam-backend", help="pyvirtualcam backend (default: the system's; "
                   "'record' keeps the frames in memory, a dry run)")
    p.add_argument("--vcam-y4m", help="also write what the virtual camera sends to this .y4m")
    p.add_argument("--echo", action="store_true",
                   help="no cloning: every target shows the frame sent (a latency baseline)")
    add_mapping_options(p)
    p.set_defaults(run=run)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise AamcloneError(f"--vcam-size {text}: give WIDTHxHEIGHT, e.g. 1280x720") from None
    if w < 16 or h < 16 or w % 2 or h % 2:
        raise AamcloneError(f"--vcam-size {text}: needs even sizes of at least 16")
    return w, h


def check_port(host: str, port: int) -> None:
    """Fail now, in one line, if the address cannot be served on."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn: TIME_WAIT is fine
        try:
            s.bind((host, port))
        except OSError as exc:
            raise AamcloneError(f"cannot serve on {host}:{port}: {exc.strerror or exc} (is "
                                "another server using the port? give --port)") from None


def make_guard(args: argparse.Namespace):
    """The server's Host, Origin and token rules from the options; refuses a server that
    other machines can reach without a token."""
    from ..live import Guard, is_loopback, new_token

    if args.no_token and args.token:
        raise AamcloneError("give --token or --no-token, not both")
    if args.no_token and not is_loopback(args.host):
        raise AamcloneError(f"--host {args.host} reaches this server from other machines: it "
                            "needs a token (leave out --no-token)")
    if args.token is not None and len(args.token) < 8:
        raise AamcloneError("--token: use at least 8 characters")
    if args.max_clients < 1 or not args.max_fps > 0:
        raise AamcloneError("--max-clients and --max-fps must be positive")
    token = None if args.no_token else (args.token or new_token())
    return Guard(args.host, args.port, token, tuple(args.allow_host))


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from ..live import LiveConfig, LiveServer, VirtualCamera, cached_model_path, create_app
    from ..live._server import UVICORN_OPTIONS
    from ..training import canonical_frame

    settings = clone_settings(args)
    guard = make_guard(args)
    check_port(args.host, args.port)
    vcam_size = parse_size(args.vcam_size)
    source = args.source
    if source is not None and source.isdigit() and not Path(source).exists():
        source = int(source)
    cache = cached_model_path(cache_dir=args.cache)
    if args.recalibrate and cache.exists():
        cache.unlink()
    source_model = None
    if args.source_model or source is not None:
        source_model = load_or_build(args.source_model, str(args.source or ""),
                                     option="--source-model")
    targets = load_targets(args.target, source_model or canonical_frame())
    config = LiveConfig(targets, source_model, source, cache, Path(args.record_dir),
                        settings, echo=args.echo, guard=guard,
                        max_clients=args.max_clients, max_fps=args.max_fps)
    server = LiveServer(config)
    app = create_app(config, server)
    vcam = None
    if args.vcam:
        name = args.vcam_target or server.names[0]
        vcam = VirtualCamera(server.hub, name, vcam_size, args.vcam_fps, args.vcam_backend,
                             args.vcam_y4m)
        print(f"virtual camera {vcam.device}: target {name} at {vcam_size[0]}x{vcam_size[1]}, "
              f"{args.vcam_fps:g} fps")
    page, streams = guard.urls(server.names)
    print(f"aamclone live: open {page} (targets: {', '.join(server.names)}; Ctrl-C stops)")
    print("MJPEG streams (for OBS, a media or browser source with the URL):\n  "
          + "\n  ".join(streams))
    sys.stdout.flush()
    try:
        uvicorn.Server(uvicorn.Config(app, host=args.host, port=args.port,
                                      log_level="warning", **UVICORN_OPTIONS)).run()
    finally:
        if vcam is not None:
            vcam.close()
    return 0
