"""The C templates under ``tscontrol/codegen/templates/`` and their placeholder substitution.

A template is a real ``.c``/``.h``/``Makefile`` file with ``@NAME@`` markers.  A marker
alone on its line is a *block*: the line is replaced by the value, which is empty or ends
with a newline.  Any other marker is replaced in place.  Every marker must get a value and
every value must have a marker, so a renamed placeholder fails loudly.
"""

from __future__ import annotations

import re
from functools import lru_cache
from importlib import resources

from tscontrol.errors import TscontrolError

_MARKER = re.compile(r"^@(?P<block>[A-Z][A-Z0-9_]*)@\n|@(?P<inline>[A-Z][A-Z0-9_]*)@", re.M)


@lru_cache(maxsize=None)
def load(name: str) -> str:
    """The text of ``templates/<name>`` (package data, so also in a non-editable install)."""
    return resources.files("tscontrol.codegen").joinpath("templates", name).read_text()


def render(name: str, **values) -> str:
    """``templates/<name>`` with every ``@KEY@`` replaced by ``str(values[KEY])``."""
    text = load(name)
    used = {m.group("block") or m.group("inline") for m in _MARKER.finditer(text)}
    missing, unused = used - values.keys(), values.keys() - used
    if missing or unused:
        raise TscontrolError(f"codegen template {name}: missing {sorted(missing)}, unused {sorted(unused)}")

    def sub(m):
        key = m.group("block") or m.group("inline")
        v = str(values[key])
        if m.group("block") and v and not v.endswith("\n"):
            raise TscontrolError(f"codegen template {name}: block @{key}@ must end with a newline")
        return v

    return _MARKER.sub(sub, text)  # one pass: a value is never scanned for markers
