"""``trunkplan serve``: the planning service (embedded simulated controller by default)."""

from __future__ import annotations

import argparse
import ipaddress
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=None, help="bind address (default 127.0.0.1, or TRUNKPLAN_HOST)")
    parser.add_argument("--port", type=int, default=None, help="port (default 8000, or TRUNKPLAN_PORT)")
    parser.add_argument("--controller", default=None, metavar="tcp://HOST:PORT",
                        help="drive this controller instead of the embedded simulator")
    parser.add_argument("--scenes-dir", type=Path, default=None,
                        help="scenes folder (default: the shipped scenes, or TRUNKPLAN_SCENES_DIR)")
    parser.add_argument("--workers", type=int, default=None, help="planning processes (default 2)")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args: argparse.Namespace) -> int:
    from trunkplan.service.settings import Settings  # light: bad settings are refused before the heavy imports

    overrides = {k: v for k, v in {"host": args.host, "port": args.port, "controller": args.controller,
                                   "scenes_dir": args.scenes_dir, "pool_size": args.workers}.items() if v is not None}
    from pydantic import ValidationError

    try:
        settings = Settings(**overrides)
    except ValidationError as exc:  # one short line a problem, naming the setting (never a token's value)
        for err in exc.errors(include_url=False, include_input=False):
            name = ".".join(str(x) for x in err["loc"])
            msg = err["msg"].removeprefix("Value error, ")
            var = f"TRUNKPLAN_{name.upper()}"
            print(f"trunkplan serve: {var}: {msg.removeprefix(name + ': ')}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"trunkplan serve: {exc}", file=sys.stderr)
        return 2
    if not is_loopback(settings.host):  # planning off loopback needs a token too
        settings = settings.model_copy(update={"open_planning": False})
    if not is_loopback(settings.host) and settings.api_token is None:
        print(f"trunkplan serve: refusing to listen on {settings.host}, which is not a loopback address, without "
              "an API token: set TRUNKPLAN_API_TOKEN (commanding hardware needs it)", file=sys.stderr)
        return 2
    if not settings.scenes_dir.is_dir():
        print(f"trunkplan serve: scenes folder {settings.scenes_dir} does not exist (--scenes-dir)", file=sys.stderr)
        return 2
    import uvicorn
    from trunkplan.service.app import create_app

    app = create_app(settings)
    print(f"trunkplan: serving on http://{settings.host}:{settings.port} (docs at /docs); scenes from "
          f"{settings.scenes_dir}", file=sys.stderr)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    return 0
