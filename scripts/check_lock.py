"""Check that every package installed in this venv is pinned, at its installed version, in the lock.

Usage: ``python scripts/check_lock.py REQUIREMENTS [REQUIREMENTS ...]`` with the exported
requirement files the venv was built from (``requirements/*.txt``). The project itself
(installed editable from the source tree) is the one exception. Exits 1 with one line per
package that is missing from the lock or installed at another version, 0 otherwise.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;([^\\]*))?")
PROJECT = "flotilla"


def canonical(name: str) -> str:
    """The normalized form of a distribution name (PEP 503)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(paths: list[str]) -> dict[str, str]:
    """Name -> version of every ``name==version ; marker`` line whose marker holds here."""
    from packaging.markers import Marker  # pinned in requirements/bootstrap.txt

    out: dict[str, str] = {}
    for path in paths:
        for line in Path(path).read_text().splitlines():
            m = _PIN.match(line)
            if m and (not m.group(3) or Marker(m.group(3).strip()).evaluate()):
                out[canonical(m.group(1))] = m.group(2)
    return out


def main(argv: list[str]) -> int:
    """Compare the installed distributions with the pins; print what differs."""
    if not argv:
        print("usage: check_lock.py REQUIREMENTS [REQUIREMENTS ...]", file=sys.stderr)
        return 2
    locked = pins(argv)
    bad = []
    for dist in metadata.distributions():
        name = canonical(dist.metadata["Name"])
        if name == PROJECT:
            continue
        if name not in locked:
            bad.append(f"{name} {dist.version}: installed but not in the lock")
        elif locked[name] != dist.version:
            bad.append(f"{name} {dist.version}: the lock pins {locked[name]}")
    for line in sorted(bad):
        print(f"check_lock: {line}", file=sys.stderr)
    if not bad:
        print(f"check_lock: every installed package is pinned in the lock ({len(locked)} pins)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
