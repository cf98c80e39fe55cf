"""``lspe-offline VERB ...``: parse, call the library, print.

Each verb lives in its own module of this package and declares ``HELP`` (its
one line in ``lspe-offline --help``), ``CONFIG`` (its config dataclass) and
``run(cfg, args)``; :func:`lspe_offline_cli.common.register` builds its parser
from them. Verbs are found by listing the package, so adding one touches no
other file.

Only the verb asked for is registered in full: its config class, and with it
torch and LeRobot, are imported as it is registered. The others are listed
by their ``HELP`` alone, so ``lspe-offline --help`` (and ``info`` on a bag)
start in a fraction of a second.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys

from lspe_offline_cli.common import register

from lspe_offline import __version__
from lspe_offline.errors import LspeError

log = logging.getLogger("lspe_offline")


def verb_modules() -> dict[str, str]:
    """Verb name -> module name of this package (``train-policy`` -> ``train_policy``), sorted."""
    package = importlib.import_module("lspe_offline_cli")
    names = sorted(m.name for m in pkgutil.iter_modules(package.__path__))
    return {n.replace("_", "-"): n for n in names if n not in ("main", "common") and not n.startswith("_")}


def requested_verb(argv: list[str]) -> str | None:
    """The first word of ``argv`` that is not an option: the verb (the top-level options take no value)."""
    return next((arg for arg in argv if not arg.startswith("-")), None)


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The parser, with ``verb`` registered in full (every verb when None) and the rest listed."""
    parser = argparse.ArgumentParser(
        prog="lspe-offline",
        description="Latent State-Predictive Exploration from recorded robot runs.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="debug logging, and the encoders' own lines (LeRobot's codec, libav's mp4 notes)")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    subparsers = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for name, module_name in verb_modules().items():
        module = importlib.import_module(f"lspe_offline_cli.{module_name}")
        if verb is None or name == verb:
            register(subparsers, name, module)
        else:
            subparsers.add_parser(name, help=module.HELP)
    for sub in subparsers.choices.values():  # after the verb too: ``lspe-offline convert BAG --verbose``
        sub.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                         help="debug logging, and the encoders' own lines")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # numexpr (pandas imports it; evo brings it) logs "defaulting to N threads" without this, in every
    # process a benchmark spawns too; N is what it would default to.
    os.environ.setdefault("NUMEXPR_MAX_THREADS", str(os.cpu_count() or 1))
    verb = requested_verb(argv)
    # No verb (plain --help, --version, a typo) lists them all without importing any stage.
    parser = build_parser(verb if verb in verb_modules() else "")
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")
    try:
        result = args.func(args)
    except LspeError as exc:
        print(f"lspe-offline {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lspe-offline {args.verb}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
