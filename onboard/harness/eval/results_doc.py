"""docs/RESULTS.md as named sections, each owned and rewritten by the one command that measures it.

Several commands publish measurements (`oasis eval --write-docs`, `oasis bench perception --dataset ...
--write-docs`, `oasis bench demo --write-docs`, ...). Each replaces only its own section, delimited by
HTML comments that Markdown renderers do not show::

    <!-- oasis:section NAME begin -->
    ...generated Markdown...
    <!-- oasis:section NAME end -->

so a command never erases what another one measured. Sections are kept in the order they first
appeared; a new section is appended at the end.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

TITLE = "# OASIS results\n"
PREAMBLE = (
    "Every section below was written by the command named in it, on the machine and load stated there; "
    "rerun that command to regenerate the section (each command rewrites only its own section).\n"
)
_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


def _markers(name: str) -> tuple[str, str]:
    if not _NAME.match(name):
        raise ValueError(f"section name {name!r}: use lower-case letters, digits, '-' and '_'")
    return f"<!-- oasis:section {name} begin -->", f"<!-- oasis:section {name} end -->"


def read_section(path: Path, name: str) -> str | None:
    """The body of section `name` in `path`, or None when the file or the section does not exist."""
    begin, end = _markers(name)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        return None
    return text[i + len(begin) : j].strip("\n") + "\n"


def write_section(path: Path, name: str, body: str) -> Path:
    """Replace (or append) section `name` of the Markdown file `path` with `body`, atomically.

    Text outside the section is kept byte for byte. A file without any section (the single-page
    layout of earlier versions) is replaced by the title, the preamble and this section.
    """
    path = Path(path)
    begin, end = _markers(name)
    block = f"{begin}\n{body.strip(chr(10))}\n{end}\n"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        text = ""
    if "<!-- oasis:section " not in text:
        text = f"{TITLE}\n{PREAMBLE}\n"
    i, j = text.find(begin), text.find(end)
    if i >= 0 and j > i:
        text = text[:i] + block + text[j + len(end) :].lstrip("\n")
    else:
        text = text.rstrip("\n") + "\n\n" + block
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
