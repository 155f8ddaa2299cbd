"""Work-arounds for TorchRL / tensordict behaviour, kept in one place."""
from __future__ import annotations

from tensordict.nn import TensorDictModuleBase


def keys_as_properties_on_bases(cls: type) -> None:
    """Turn the list ``in_keys``/``out_keys`` of ``cls``'s bases into properties.

    ``TensorDictModuleBase.__new__`` turns a class's list ``in_keys``/``out_keys``
    (e.g. ``TD3Loss.out_keys``) into properties, but only for the class being
    instantiated; a subclass of a TorchRL loss then fails in ``select_out_keys``.
    Call this from the subclass's ``__new__`` before ``super().__new__(cls)``.
    """
    for klass in cls.__mro__[1:]:
        if any(isinstance(klass.__dict__.get(k), (list, tuple)) for k in ("in_keys", "out_keys")):
            TensorDictModuleBase.__new__(klass)


__all__ = ["keys_as_properties_on_bases"]
