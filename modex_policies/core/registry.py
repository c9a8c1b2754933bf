"""The method registry: one name per method of the zoo, and how to build or load it.

Modelled on robomimic's ``register_algo_factory_func`` and LeRobot's ``make_policy``: evaluation,
the checkpoint loader and (later) the benchmark tables know only names and the
:class:`~modex_policies.core.interface.Policy` interface, never a concrete class.

A method names its policy class by import path (``"package.module:Class"``), imported only when
the method is used, so registering costs nothing. Checkpoints name their method in their
metadata; :func:`modex_policies.core.checkpoint.load_policy` refuses classes that no registered
method declares, so a file can never make the loader import arbitrary code.

Built-in methods are registered by the packages that implement them (``modex_policies``
registers MoDex-BC and MoDex, ``baselines`` its baselines), imported lazily on the first lookup.
A user's method::

    from modex_policies.core.registry import Method, register_method
    register_method(Method("my-agent", "my_package.agent:MyPolicy", display_name="My agent"))
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

#: Packages whose import registers built-in methods (looked up lazily, missing ones skipped).
BUILTIN_PACKAGES: tuple[str, ...] = ("modex_policies", "baselines")


@dataclass(frozen=True)
class Method:
    """A registered method.

    Attributes:
        name: registry id (lower case, e.g. ``"modex-bc"``); checkpoints store it.
        policy_class: import path ``"module:Class"`` of its :class:`Policy` implementation.
            A checkpointable class is an ``nn.Module`` with a ``config`` attribute (``to_json()``)
            and a class attribute ``config_class`` (``from_dict``), built as ``cls(config)``;
            it may define ``validate_state(tensors)`` (a static method raising ``ValueError``
            naming a tensor whose values it cannot act with), which ``load_policy`` calls.
        display_name: the name in result tables (e.g. ``"MoDex-BC"``).
        description: one line for ``--help`` listings.
        needs_checkpoint: whether the method is loaded from a checkpoint (``load_policy``);
            ``False``: built as ``cls()`` (e.g. the privileged expert).
    """

    name: str
    policy_class: str
    display_name: str = ""
    description: str = ""
    needs_checkpoint: bool = True

    def __post_init__(self) -> None:
        if not self.name or self.name != self.name.strip().lower():
            raise ValueError(f"method name must be a non-empty lower-case id, got {self.name!r}")
        module, sep, attr = self.policy_class.partition(":")
        if not (module and sep and attr):
            raise ValueError(
                f"Method {self.name!r}: policy_class must be 'module:Class', "
                f"got {self.policy_class!r}"
            )

    @property
    def class_name(self) -> str:
        return self.policy_class.partition(":")[2]

    @property
    def title(self) -> str:
        return self.display_name or self.name

    def load_class(self) -> type:
        module, _, attr = self.policy_class.partition(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as e:
            raise ValueError(
                f"method {self.name!r}: cannot import {self.policy_class} ({e})"
            ) from None


_METHODS: dict[str, Method] = {}
_builtins_loaded = False


def register_method(method: Method, *, replace: bool = False) -> Method:
    """Add ``method`` to the registry; a second method of the same name needs ``replace``."""
    old = _METHODS.get(method.name)
    if old is not None and old != method and not replace:
        raise ValueError(
            f"a method named {method.name!r} is already registered ({old.policy_class}); "
            "pass replace=True to override it"
        )
    _METHODS[method.name] = method
    return method


def _load_builtins() -> None:
    global _builtins_loaded
    if _builtins_loaded:
        return
    _builtins_loaded = True
    for package in BUILTIN_PACKAGES:
        try:
            importlib.import_module(package)
        except ModuleNotFoundError as e:
            if e.name != package:  # the package exists but one of its imports is missing
                raise


def methods() -> dict[str, Method]:
    """Every registered method, by name (built-ins included)."""
    _load_builtins()
    return dict(_METHODS)


def get_method(name: str) -> Method:
    """The method registered as ``name``.

    Raises:
        ValueError: unknown name (the message lists the registered ones).
    """
    registry = methods()
    if name not in registry:
        raise ValueError(f"unknown method {name!r}; registered: {sorted(registry)}")
    return registry[name]


def methods_for_class(class_name: str) -> list[Method]:
    """Registered methods implemented by the class called ``class_name`` (import-free)."""
    return [m for m in methods().values() if m.class_name == class_name]
