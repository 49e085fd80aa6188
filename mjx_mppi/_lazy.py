"""Public names resolved on first use (PEP 562), so importing a package imports no JAX.

The command line sets XLA's flags before JAX starts, and ``import mjx_mppi`` stays cheap: each
package's ``__init__`` lists its public names and the private module that defines each, and
the module is imported when the name is first read.
"""

from __future__ import annotations

import importlib
import sys

from mjx_mppi._errors import require_extra


def lazy_exports(package: str, names: dict[str, str], requires: tuple[str, str] | None = None):
    """``(__getattr__, __dir__, __all__)`` for ``package`` whose public ``names`` map to the
    private module (relative, e.g. ``"._planner"``) that defines each. ``requires`` =
    ``(module, extra)``: an optional dependency the names need, refused by name
    (``MissingExtraError``: the install command) when it is not installed."""

    def __getattr__(name: str):
        if name not in names:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        if requires is not None:
            require_extra(requires[0], requires[1], f"{package}.{name}")
        value = getattr(importlib.import_module(names[name], package), name)
        setattr(sys.modules[package], name, value)
        return value

    exported = sorted(names)

    def __dir__() -> list[str]:
        return exported

    return __getattr__, __dir__, exported
