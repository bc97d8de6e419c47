"""Named layouts of flat vectors: one definition (name -> slice) for SX and numpy code.

A :class:`Layout` is an ordered list of fields, each a name with a size (or a nested
layout).  It gives the slice of every field, reads and writes fields of a vector by name,
packs a vector from named parts and lists one label per element.  The same object serves
``casadi.SX`` expressions (read with :meth:`Layout.get`, build with :meth:`Layout.pack`)
and numpy arrays (read with :meth:`Layout.get`, write in place with :meth:`Layout.set`), so
the controller's memory, its diagnostics and the drive loop's state are laid out once.

Example::

    MEM = Layout([("x_prior", 5), ("duty_loaded", 3, ("duty_a", "duty_b", "duty_c"))])
    MEM.get(mem, "duty_loaded")          # mem[5:8], SX or numpy
    MEM.pack(x_prior=x, duty_loaded=d)   # ca.vertcat in field order (SX), or a numpy array
    LOOP = Layout([("x_plant", 6), ("mem", MEM)])
    LOOP.slice("mem.duty_loaded")        # slice(11, 14)
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from tscontrol.errors import InputError


class Layout:
    """An ordered set of named fields of a flat vector.

    Parameters
    ----------
    fields : sequence of tuples
        ``(name, size)``, ``(name, size, labels)`` or ``(name, layout)``.  A field of size 1
        is a scalar (:meth:`get` returns the element, not a slice); ``labels`` names its
        elements (default: the field name for a scalar, ``name0, name1, ...`` otherwise);
        a nested :class:`Layout` lends its labels and is reached with dotted names
        (``"mem.duty_loaded"``).
    """

    def __init__(self, fields: Sequence[tuple]):
        self._fields: dict[str, tuple[int, int, Layout | None]] = {}
        labels: list[str] = []
        start = 0
        for spec in fields:
            name, what = spec[0], spec[1]
            if name in self._fields or "." in name:
                raise InputError(f"field name {name!r} is repeated or contains a dot")
            if isinstance(what, Layout):
                size, sub, lab = what.size, what, what.labels
            else:
                size, sub = int(what), None
                lab = tuple(spec[2]) if len(spec) > 2 else (
                    (name,) if size == 1 else tuple(f"{name}{i}" for i in range(size)))
                if len(lab) != size:
                    raise InputError(f"field {name!r}: {len(lab)} labels for {size} elements")
            self._fields[name] = (start, size, sub)
            labels.extend(lab)
            start += size
        self.size = start
        self.labels = tuple(labels)

    @property
    def names(self) -> tuple[str, ...]:
        """The top-level field names in order."""
        return tuple(self._fields)

    def _find(self, name: str) -> tuple[int, int]:
        head, _, rest = name.partition(".")
        try:
            start, size, sub = self._fields[head]
        except KeyError:
            raise InputError(f"no field {head!r} in the layout (fields: {', '.join(self._fields)})") from None
        if rest:
            if sub is None:
                raise InputError(f"field {head!r} has no sub-fields")
            s0, n = sub._find(rest)
            return start + s0, n
        return start, size

    def slice(self, name: str) -> slice:
        """The slice of field ``name`` in the flat vector."""
        start, size = self._find(name)
        return slice(start, start + size)

    def index(self, name: str) -> int:
        """The index of a scalar field (or the first element of a longer one)."""
        return self._find(name)[0]

    def get(self, vec, name: str):
        """Field ``name`` of ``vec`` (SX, DM or numpy): an element for a size-1 field, else a slice."""
        start, size = self._find(name)
        return vec[start] if size == 1 else vec[start:start + size]

    def set(self, vec: np.ndarray, name: str, value) -> np.ndarray:
        """Write ``value`` into field ``name`` of the numpy vector ``vec`` (in place; returned)."""
        vec[self.slice(name)] = np.asarray(value, float).ravel() if np.ndim(value) else value
        return vec

    def pack(self, **parts):
        """The vector from every top-level field, in layout order.

        ``ca.vertcat`` of the parts when any of them is CasADi, else a numpy array.  Every
        field must be given (no defaults: a forgotten field is an error, not a zero).
        """
        missing = [n for n in self._fields if n not in parts]
        extra = [n for n in parts if n not in self._fields]
        if missing or extra:
            raise InputError(f"pack: missing fields {missing}, unknown fields {extra}")
        vals = [parts[n] for n in self._fields]
        if any(isinstance(v, (ca.SX, ca.MX, ca.DM)) for v in vals):
            return ca.vertcat(*vals)
        out = np.concatenate([np.asarray(v, float).ravel() for v in vals])
        if out.size != self.size:
            raise InputError(f"pack: {out.size} elements for a layout of {self.size}")
        return out

    def zeros(self) -> np.ndarray:
        """A numpy vector of zeros of this layout's size."""
        return np.zeros(self.size)

    def __len__(self) -> int:
        return self.size

    def __repr__(self) -> str:
        return "Layout(" + ", ".join(f"{n}[{s}:{s + k}]" for n, (s, k, _) in self._fields.items()) + ")"
