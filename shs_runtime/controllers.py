"""User controllers: `shs-run --controller NAME` for controllers that are not the runtime's own.

NAME is either an entry point of the ``shs_runtime.controllers`` group (a package declares

    [project.entry-points."shs_runtime.controllers"]
    my-walker = "my_package.walker:Walker"

in its pyproject.toml), or ``package.module:Attribute`` importable from the Python path. The
attribute is a class (or any factory) called with the run configuration's
`controller_options` as keyword arguments; what it returns must implement
`policies.controller.Controller` (``name``, ``reset(state, context)``, ``step(state, command)``).
Everything the runtime does around a controller (ramp, hold, the PD layer, safety, recordings,
telemetry) applies to it unchanged; it is told the base-velocity command (``--velocity``) in
`TaskCommand.base_velocity`.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import re
from collections.abc import Mapping
from typing import Any

from hal.errors import ConfigError
from policies.controller import Controller

ENTRY_POINT_GROUP = "shs_runtime.controllers"
_MODULE_ATTR = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")


def entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    """The installed user controllers, by name."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def is_user_controller(name: str) -> bool:
    """`name` names an installed entry point or looks like ``module:Attribute``."""
    return bool(_MODULE_ATTR.match(name)) or name in entry_points()


def load_user_controller(
    name: str, options: Mapping[str, Any] | None = None, *, key: str = "--controller"
) -> Controller:
    """Build the user controller `name` (an entry point or ``module:Attribute``) with `options`.

    Raises:
        ConfigError: naming `key`: unknown entry point (listing the installed ones), a module
            that cannot be imported, a missing attribute, a factory that refuses the options or
            raises, or an object that is not a controller.
    """
    eps = entry_points()
    if name in eps:
        target, where = eps[name].value, f"entry point '{name}' ({eps[name].value})"
    elif _MODULE_ATTR.match(name):
        target, where = name, name
    else:
        raise ConfigError(
            "unknown controller",
            source="argument",
            key=key,
            expected=f"bracing, hold, policy, modular, an entry point of {ENTRY_POINT_GROUP} "
            f"({', '.join(sorted(eps)) or 'none installed'}), or package.module:Class",
            found=name,
        )
    module_name, _, attr = target.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(
            f"cannot import the controller's module: {exc}",
            source="argument",
            key=key,
            expected="an importable module",
            found=module_name,
        ) from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(
                "the module has no such attribute",
                source="argument",
                key=key,
                expected=f"{attr} in {module_name}",
                found=where,
            )
        obj = getattr(obj, part)
    if not callable(obj):
        raise ConfigError("not a class or factory", source="argument", key=key, expected="a callable", found=where)
    try:
        controller = obj(**dict(options or {}))
    except TypeError as exc:
        raise ConfigError(
            f"the controller refused its options: {exc}",
            source="argument",
            key="controller_options",
            expected=f"the keyword arguments of {where}",
            found=sorted(options or {}),
        ) from exc
    except ConfigError:
        raise
    except Exception as exc:  # the user's constructor: its error, named, before anything moves
        raise ConfigError(
            f"building the controller failed: {type(exc).__name__}: {exc}", source="argument", key=key, found=where
        ) from exc
    if not isinstance(controller, Controller):
        raise ConfigError(
            "not a controller",
            source="argument",
            key=key,
            expected="an object with name, reset(state, context) and step(state, command)",
            found=f"{where} -> {type(controller).__name__}",
        )
    return controller
