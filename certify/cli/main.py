"""The `certify` command: the one entry point of the toolkit.

Every failure the user can cause (bad arguments, missing or malformed files) ends with a one-line
`certify: error: ...` on stderr and exit status 2, never a traceback; so does an error of the
operating system (a full disk, a read-only place), with exit status 1.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Sequence

from certify.user_input import UserError

from .moot import refuse_options_without_effect
from .parser import build_parser


def main(argv: Sequence[str] | None = None) -> int:
    from common import signals
    from common.files import UnreadableFile
    from common.outputs import OutputError

    parser = build_parser()
    try:
        with signals.terminate_on_sigterm():  # the CLI is the edge: library calls never do this
            args = parser.parse_args(argv)
            args.argv = list(sys.argv[1:] if argv is None else argv)  # what the command was: read once, here
            refuse_options_without_effect(args, parser)
            _check_environment()
            code = int(args.func(args) or 0)
        if signals.requested():  # raised inside a finalizer and swallowed there
            raise signals.Terminated()
        return code
    except BaseException as e:
        # a SIGTERM can land inside a library's cleanup, which then fails with an error of its own
        # (zipfile's close inside np.savez, say): once the signal was requested, that is the cause
        if signals.requested() or isinstance(e, signals.Terminated):
            print("certify: terminated", file=sys.stderr)
            return 143
        if isinstance(e, (UserError, OutputError, UnreadableFile)):
            print(f"certify: error: {_one_line(e)}", file=sys.stderr)
            return 2
        if isinstance(e, KeyboardInterrupt):
            print("certify: interrupted", file=sys.stderr)
            return 130
        if isinstance(e, BrokenPipeError):  # the reader of stdout went away (| head): nothing to say
            with contextlib.suppress(OSError):
                sys.stdout = open(os.devnull, "w")  # so the interpreter's final flush does not fail again
            return 141
        if isinstance(e, OSError):  # the system refused a read or a write (disk full, a read-only place)
            print(f"certify: error: {_os_error(e)}", file=sys.stderr)
            return 1
        raise


def _check_environment() -> None:
    """Variables of the environment that choose how a run computes, checked before any work."""
    from envs.vector_env import default_backend

    try:
        default_backend()
    except ValueError as e:
        raise UserError(str(e)) from None


def _os_error(e: OSError) -> str:
    """One line for an error of the operating system: what failed, on which path."""
    what = e.strerror or _one_line(e) or type(e).__name__
    paths = [str(p) for p in (e.filename, e.filename2) if p is not None]
    return _one_line(f"{what}: {' -> '.join(paths)}" if paths else what)


def _one_line(e: Exception) -> str:
    """One line, with every control and format character of text that came from a file or an
    argument made visible (an ANSI escape or U+202E in a file must not reach the terminal raw)."""
    from common.shown_text import shown

    return " ".join(shown(e).split())


if __name__ == "__main__":
    sys.exit(main())
