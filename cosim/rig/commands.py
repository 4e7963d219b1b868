"""What every command of the rig shares: exit codes, help texts, interruption.

Exit codes of every ``cosim`` command: 0 success, 1 a run or tool failed,
2 bad input (options, files, parameters), 130 interrupted (Ctrl-C / SIGINT or
SIGTERM, 128 + SIGINT as shells report it).  The master's ``cosim`` entry
point maps the exceptions: ``ValueError``/``OSError`` and ``SspError`` to 2,
any other ``CosimError`` to 1; :func:`interruptible` maps an interruption to 130.
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing.util
import gc
import signal
import sys
import threading

__all__ = ["EXIT_OK", "EXIT_FAILURE", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED", "HelpFormatter",
           "Interrupted", "interruptible", "raise_if_interrupted"]

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

#: How the master words a run that SIGINT or SIGTERM stopped (``InterruptedRun``).
_INTERRUPTED_RUN = "run interrupted by "


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Description and epilog as written; every option's help ends with its default.

    An option whose help already says its default (the word "default"), a
    flag (default False) and an option without a default (None) are left as
    written: their help must say what happens without them.
    """

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text.lower() or action.default in (None, False, argparse.SUPPRESS)
                or (not action.option_strings and action.nargs not in ("?", "*"))):
            return text
        return f"{text} (default: %(default)s)"


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signal_name`` says which."""

    def __init__(self, signal_name: str = "SIGINT"):
        super().__init__(signal_name)
        self.signal_name = signal_name


#: Signals an :func:`interruptible` command received.  A signal handler raises
#: where the interpreter happens to be, which may be a garbage-collector
#: callback that swallows the exception: the record keeps the signal.
_RECEIVED: list = []


def raise_if_interrupted(message: str = "") -> None:
    """Raise :class:`Interrupted` when a signal arrived, or a master run's
    ``message`` says a signal stopped it."""
    if _RECEIVED:
        raise Interrupted(_RECEIVED[0])
    if (message or "").startswith(_INTERRUPTED_RUN):
        raise Interrupted(message[len(_INTERRUPTED_RUN):].split()[0])


def _on_signal(signum, frame):
    name = signal.Signals(signum).name
    _RECEIVED.append(name)
    raise Interrupted(name)


def _quiet_interruption(hook, unraisable) -> None:
    """``sys.unraisablehook``: an :class:`Interrupted` raised where Python cannot
    raise (a garbage-collector callback) is already in ``_RECEIVED``; say nothing."""
    if not isinstance(unraisable.exc_value, Interrupted):
        hook(unraisable)


def interruptible(what: str):
    """Decorate a command handler: Ctrl-C or SIGTERM ends it with one line and exit 130.

    ``what`` completes the message, e.g. ``"no report written"``: ``cosim:
    error: interrupted by SIGTERM; no report written``.
    """
    def decorate(handler):
        @functools.wraps(handler)
        def run(args):
            main = threading.current_thread() is threading.main_thread()
            _RECEIVED.clear()
            previous = ({sig: signal.signal(sig, _on_signal)
                         for sig in (signal.SIGINT, signal.SIGTERM)} if main else {})
            unraisable = sys.unraisablehook
            sys.unraisablehook = functools.partial(_quiet_interruption, unraisable)
            try:
                code = handler(args)
                if not _RECEIVED:
                    return code
                name = _RECEIVED[0]
            except KeyboardInterrupt as e:
                name = getattr(e, "signal_name", "SIGINT")
            finally:
                sys.unraisablehook = unraisable
                for sig, handler_before in previous.items():
                    signal.signal(sig, handler_before)
            # the interrupted frames are gone now: collect what they held (worker
            # pools and their semaphores) before ``cosim`` leaves with os._exit
            gc.collect()
            # and unregister the semaphores of worker pools stopped mid-run, as a normal
            # interpreter exit would: else multiprocessing's resource tracker warns of leaks
            # after our last line
            multiprocessing.util._run_finalizers(0)
            print(f"cosim: error: interrupted by {name}; {what}", file=sys.stderr, flush=True)
            return EXIT_INTERRUPTED
        return run
    return decorate
