"""The scikit-learn estimator contract, shared by the calibrators.

Parameters are the ``__init__`` arguments, stored unchanged under their own names;
:meth:`get_params` / :meth:`set_params` read and write them, as scikit-learn's
``BaseEstimator`` does (without depending on scikit-learn).
"""

from __future__ import annotations

import inspect
from typing import Any, Self


class Estimator:
    """Mixin: ``get_params``, ``set_params`` and a ``repr`` from the ``__init__`` signature."""

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [n for n, p in sig.parameters.items() if n != "self" and p.kind != p.VAR_KEYWORD]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor parameters (scikit-learn contract)."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> Self:
        """Set constructor parameters (scikit-learn contract); returns self."""
        valid = self._param_names()
        for key, value in params.items():
            if key not in valid:
                raise ValueError(f"unknown parameter {key!r}; valid: {', '.join(valid)}")
            setattr(self, key, value)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"
