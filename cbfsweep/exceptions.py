"""The exceptions of cbfsweep: one root, a few subclasses that say which input was wrong."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence


class CbfsweepError(Exception):
    """Root of every error cbfsweep raises on purpose.

    The CLI turns any ``CbfsweepError`` into one line on stderr and exit code 2.

    An error about an input names the input by its field (the parameter or attribute it came
    in, e.g. ``simulate_cv``) and carries it: :attr:`field` and :attr:`value`. A message that
    names inputs writes each as ``{name}`` and lists the names in ``inputs``; ``str(error)``
    writes them as field names, and a caller that calls its inputs otherwise (the CLI: by its
    flags) shows :meth:`naming` with its names.

    Args:
        message: What was expected and what was received; ``{name}`` for each input of
            ``inputs``.
        field: The input that was wrong (default: the first of ``inputs``).
        value: What that input held.
        inputs: The field names the message names.
    """

    def __init__(
        self,
        message: str = "",
        *,
        field: str | None = None,
        value: object = None,
        inputs: Sequence[str] = (),
    ) -> None:
        self.template = message
        self.inputs = tuple(inputs) if inputs else (() if field is None else (field,))
        self.field = field if field is not None else (self.inputs[0] if self.inputs else None)
        self.value = value
        super().__init__(self.naming({}))

    def naming(self, names: Mapping[str, str]) -> str:
        """The message with each input written as ``names`` calls it (else by its field)."""
        text = self.template
        for name in self.inputs:
            text = text.replace("{" + name + "}", names.get(name, name))
        return text

    def prefixed(self, prefix: str) -> CbfsweepError:
        """The same error (type, field, value) with ``prefix`` before its message."""
        return type(self)(
            prefix + self.template, field=self.field, value=self.value, inputs=self.inputs
        )


class ConfigError(CbfsweepError):
    """A scenario, gain, grid or TOML file is invalid."""


class ScenarioError(ConfigError):
    """A scenario is well-formed but impossible (e.g. the start pose is inside the obstacle)."""


class SolverError(CbfsweepError):
    """A QP solver is unknown, not installed, or failed outside a sweep."""


class StoreError(CbfsweepError):
    """A results database is missing, foreign, or of another schema version."""


class ModelError(CbfsweepError):
    """A gain-prediction model file is missing, invalid, or cannot answer."""


def refuse_unknown_keys(keys: Iterable[str], allowed: Sequence[str], lead: str) -> None:
    """Raise :class:`ConfigError` ``"<lead> <unknown keys>; available: <allowed>"`` when
    ``keys`` (a table's) holds any not in ``allowed``; the unknown ones sorted."""
    unknown = sorted(set(keys) - set(allowed))
    if unknown:
        raise ConfigError(f"{lead} {', '.join(unknown)}; available: {', '.join(allowed)}")
