"""Parse a command's arguments with its real argparse parser, without running the job.

Run as a script by tests/test_docs.py: reads a JSON list of targets on stdin and writes one
verdict per target (``null`` when the arguments parse, else the parser's message) as JSON to
stdout. A target is ``{"kind": "module" | "script" | "entry", "name": ..., "argv": [...]}``:
``python -m name argv``, ``python name argv`` or a console script ``module:function``.

Each target runs in a forked child of this process (the heavy imports are shared): the child
replaces ``argparse.ArgumentParser.parse_known_args`` by one that stops the program as soon as the
outermost parse succeeds, so nothing after the parse (the job) runs. A program that returns
without parsing, or still runs after a time limit, is reported: it would have run the job.
"""
from __future__ import annotations

import argparse
import importlib
import io
import json
import os
import runpy
import signal
import sys
import traceback

TIME_LIMIT_S = 20


class Parsed(BaseException):
    """Raised once the outermost parse succeeded: the arguments are valid."""


def stop_after_parse() -> None:
    depth = [0]

    def stopping(original):
        def parse(self, args=None, namespace=None):
            depth[0] += 1
            try:
                result = original(self, args, namespace)
            finally:
                depth[0] -= 1
            # parse_args calls parse_known_args, and a subcommand's parser is parsed inside its
            # parent's parse: only the outermost call has seen every argument
            if depth[0] == 0:
                raise Parsed
            return result
        return parse

    parser = argparse.ArgumentParser
    parser.parse_args = stopping(parser.parse_args)                  # type: ignore[method-assign]
    parser.parse_known_args = stopping(parser.parse_known_args)      # type: ignore[method-assign]


def run(target: dict) -> None:
    kind, name, argv = target["kind"], target["name"], target["argv"]
    if kind == "module":
        sys.argv = [name, *argv]
        runpy.run_module(name, run_name="__main__", alter_sys=True)
    elif kind == "script":
        sys.argv = [name, *argv]
        sys.path.insert(0, os.path.dirname(os.path.abspath(name)))
        runpy.run_path(name, run_name="__main__")
    else:
        module, _, function = name.partition(":")
        sys.argv = [target.get("prog", module), *argv]
        getattr(importlib.import_module(module), function)()


def verdict_in_child(target: dict) -> str | None:
    """The verdict, from a forked child that runs the target up to its parse."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:                                   # the child
        os.close(read)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)                        # what C code writes must not reach the verdicts
        os.dup2(devnull, 2)
        captured = io.StringIO()
        sys.stdout = sys.stderr = captured
        signal.alarm(TIME_LIMIT_S)
        stop_after_parse()
        try:
            run(target)
            message = "returned without parsing its arguments with argparse (it would run the job)"
        except Parsed:
            message = ""
        except SystemExit as exc:
            message = "" if exc.code in (0, None) else (
                f"exit status {exc.code}: " + " ".join(captured.getvalue().strip().splitlines()[-2:]))
        except BaseException:                      # an import error, a crash before the parse
            message = "failed before parsing: " + traceback.format_exc().strip().splitlines()[-1]
        with os.fdopen(write, "w") as pipe:
            pipe.write(message)
        os._exit(0)
    os.close(write)
    with os.fdopen(read) as pipe:
        message = pipe.read()
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        why = f"still running after {TIME_LIMIT_S} s" if sig == signal.SIGALRM else f"killed by signal {sig}"
        return f"{why}: it did not stop at parsing its arguments (it would run the job)"
    return message or None


def main() -> int:
    targets = json.load(sys.stdin)
    for heavy in ("numpy", "fmpy"):               # shared by the children
        importlib.import_module(heavy)
    json.dump([verdict_in_child(t) for t in targets], sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
