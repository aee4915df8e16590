"""The ``arccm`` command: synthesize, verify, simulate, campaign.

User mistakes (bad spec, bad metric file, bad option) print one line ``arccm: ...`` and exit
with code 2; a failed check exits with 1.
"""

from __future__ import annotations

import os
import signal
import sys

from ..errors import ArccmError, Interrupted, NotWritten, SynthesisFailed, printable
from .parser import build_parser

__all__ = ["build_parser", "main"]


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_interrupted)
    try:
        return args.func(args)
    except (SynthesisFailed, NotWritten) as exc:
        print(f"arccm: {exc}", file=sys.stderr)
        return 1
    except ArccmError as exc:
        print(f"arccm: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, a file removed under us: not a user mistake
        where = f"{exc.filename}: " if exc.filename else ""
        print(
            printable(f"arccm: {where}{exc.strerror or exc}; files written before are unchanged"),
            file=sys.stderr,
        )
        return 1
    except (KeyboardInterrupt, Interrupted) as exc:
        # a solver may still run in a worker thread: leave at once, nothing more is written
        code = 130 if isinstance(exc, KeyboardInterrupt) else 128 + exc.signum
        name = "interrupted" if code == 130 else f"stopped by {signal.Signals(code - 128).name}"
        print(f"arccm: {name}; files written before are unchanged", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(code)
