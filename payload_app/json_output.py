"""Machine-readable command output: stdout carries the JSON document and nothing else.

Commands that print JSON run their work inside :func:`json_stdout`: anything else printed
meanwhile (progress lines, library notices) goes to stderr, and the JSON is written to the
stream it yields, so ``payload-app ... | jq`` always parses.
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterator
from typing import Any, TextIO


@contextlib.contextmanager
def json_stdout() -> Iterator[TextIO]:
    """Redirect ``print`` to stderr while inside; yields the real stdout for the JSON."""
    real = sys.stdout
    with contextlib.redirect_stdout(sys.stderr):
        yield real


def print_json(document: Any, out: TextIO, **kwargs: Any) -> None:
    """One JSON document and a newline on ``out`` (flushed)."""
    out.write(json.dumps(document, **kwargs) + "\n")
    out.flush()
