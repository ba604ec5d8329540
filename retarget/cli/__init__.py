"""The ``retarget`` command: a thin layer over the library; errors become one line.

Commands (each in its own module, registered in :func:`_parser`):

- ``run IMAGE -o OUT``: one image (:mod:`retarget.cli.run`); also the bare form
  ``retarget IMAGE ...``: a first argument that is not a command but names a file (or
  ``-``, or looks like a path or an option) means ``run``;
- ``batch INPUTS... --out-dir DIR``: many images (:mod:`retarget.cli.batch`);
- ``serve``: the HTTP service;
- ``tables``: the paper's Tables 1 and 2;
- ``experiments fig6|fig10``: the paper's Fig. 6 and Fig. 10 (:mod:`retarget.cli.experiments`).

Exit status: 0 success, 1 failure (an error, or failed images in a batch), 2 usage
error, 130 interrupted (Ctrl-C). Errors print ``retarget: error: ...`` on one line; the
traceback only with ``--debug``.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from retarget.cli.options import UsageError

__all__ = ["main"]

DESCRIPTION = """\
Content-aware image retargeting with conformal maps of polygon meshes: change an image's
aspect ratio (or size) and keep what matters undistorted."""

EPILOG = """\
examples:
  retarget photo.jpg -o wide.jpg --aspect 16:9        (short for `retarget run ...`)
  cat photo.jpg | retarget - --size 640x480 > out.jpg
  retarget batch photos/ -r --out-dir square/ --aspect 1:1 --report report.jsonl
  retarget serve --port 8000
  retarget batch photos/ --out-dir out/ --aspect 4:3 --server http://127.0.0.1:8000
  retarget batch photos/ --out-dir out/ --aspect 1:1 --cluster local:2
  retarget tables; retarget experiments fig6

`retarget COMMAND --help` shows a command's options. Exit status: 0 success, 1 failure
(or some images failed), 2 usage error, 130 interrupted."""

USAGE = """\
retarget [--debug] IMAGE -o OUT (--aspect W:H | --size WxH) [options]
       retarget [--debug] COMMAND [options]"""


def _tables(args: argparse.Namespace) -> int:
    """``retarget tables``."""
    import json

    from retarget.tables import compute_tables, format_tables, tables_json

    rows = compute_tables()
    if args.json:
        json.dump(tables_json(rows), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_tables(rows))
    return 0


def _add_tables(commands: argparse._SubParsersAction, parents: list) -> None:
    tables = commands.add_parser(
        "tables", prog="retarget tables", parents=parents,
        help="recompute the paper's Tables 1 and 2 and compare",
        description="Compute the conformal energy matrix of every barycentric family on the "
        "regular triangle, square and hexagon and print it beside the paper's Tables 1-2.",
    )
    tables.add_argument("--json", action="store_true", help="print JSON instead of text")
    tables.set_defaults(handler=_tables)


def _add_serve(commands: argparse._SubParsersAction, parents: list) -> None:
    """``retarget serve``: the HTTP service (:mod:`service.app`) under uvicorn."""
    serve = commands.add_parser(
        "serve", prog="retarget serve", parents=parents,
        help="run the HTTP service (see service/)",
        description="Serve the HTTP API and the page at / with uvicorn. The options override "
        "RETARGET_HOST, RETARGET_PORT and RETARGET_WORKERS; the other settings "
        "(RETARGET_QUEUE_SIZE, RETARGET_MAX_BODY_BYTES, RETARGET_REQUEST_TIMEOUT, ...) come "
        "from the environment (see service/settings.py).",
    )
    serve.add_argument("--host", help="interface to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=int, help="TCP port (default 8000)")
    serve.add_argument("--workers", type=int, metavar="N",
                       help="worker pool size, jobs run at once (default: the CPU count)")
    serve.set_defaults(handler=_serve)


def _serve(args: argparse.Namespace) -> int:
    """Run uvicorn with ``service.app:app`` until interrupted."""
    # (importing `service` sets the single-thread environment the workers inherit)
    for name, value in (("HOST", args.host), ("PORT", args.port), ("WORKERS", args.workers)):
        if value is not None:
            os.environ[f"RETARGET_{name}"] = str(value)
    try:
        import uvicorn

        from service.settings import get_settings
    except ImportError as error:
        raise UsageError(f"`retarget serve` needs the service's dependencies: {error}") from None
    try:
        settings = get_settings()
    except ValueError as error:  # pydantic's ValidationError: a bad RETARGET_* variable
        raise UsageError(" ".join(str(error).split())) from None
    uvicorn.run("service.app:app", host=settings.host, port=settings.port,
                log_level=settings.log_level, timeout_graceful_shutdown=10)
    return 0


def _parser() -> argparse.ArgumentParser:
    from retarget.cli import batch, experiments, run

    # --debug is accepted before and after the command; SUPPRESS keeps the sub-parser
    # from resetting a value given before it.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show tracebacks on errors")
    parser = argparse.ArgumentParser(
        prog="retarget", usage=USAGE, description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("--version", action="version", version=f"retarget {_version()}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                     title="commands")
    parents = [common]
    run.add_parser(commands, parents)
    batch.add_parser(commands, parents)
    _add_serve(commands, parents)
    _add_tables(commands, parents)
    experiments.add_parser(commands, parents)
    return parser


def _version() -> str:
    from retarget import __version__

    return __version__


def _commands(parser: argparse.ArgumentParser) -> set[str]:
    """The names of the sub-commands registered on ``parser``."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return set(action.choices)
    return set()


def _with_default_command(argv: list[str], commands: set[str]) -> list[str]:
    """Insert ``run`` before the first argument when it is not a command.

    ``retarget photo.jpg ...``, ``retarget - ...`` and ``retarget -o out.jpg photo.jpg``
    mean ``run``; a bare word that is neither a command nor an existing file (a typo of
    a command, say) is left for argparse to reject as an invalid choice.
    """
    index = 0
    while index < len(argv) and argv[index] == "--debug":
        index += 1
    if index == len(argv):
        return argv
    first = argv[index]
    if first in commands or first in ("-h", "--help", "--version"):
        return argv
    looks_like_path = (first == "-" or first.startswith("-") or os.sep in first
                       or "/" in first or "." in first or os.path.exists(first))
    if not looks_like_path:
        return argv
    return [*argv[:index], "run", *argv[index:]]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    arguments = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    args = parser.parse_args(_with_default_command(arguments, _commands(parser)))
    debug = bool(getattr(args, "debug", False))
    try:
        return int(args.handler(args))
    except UsageError as error:
        if debug:
            raise
        print(f"retarget: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("retarget: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of stdout went away (e.g. `| head`): not worth a message.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except Exception as error:
        if debug:
            raise
        print(f"retarget: error: {_one_line(error)}", file=sys.stderr)
        return 1


def _one_line(error: BaseException) -> str:
    from retarget.cli.job import describe_error

    text = describe_error(error)
    if not isinstance(error, ValueError | OSError):
        text += " (run with --debug for the traceback)"
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
