"""Meta-tests of every configuration dataclass: each field documented, unknown keys rejected."""

import ast
import dataclasses
import inspect
import textwrap

import pytest

from bench.scenarios import Scenario
from controllers.base import Diagnostics, Reference
from controllers.ctc import CtcPid2dofConfig, CtcPidConfig
from controllers.mpc import MpcConfig
from controllers.registry import ALGORITHMS, make_config
from models.eddm.params import LumpedParams
from models.errors import ConfigError

CONFIGS = (MpcConfig, CtcPidConfig, CtcPid2dofConfig, Scenario, LumpedParams, Diagnostics, Reference)


def _documented_fields(cls) -> set[str]:
    """Fields followed by a string literal in the class body of cls or of a dataclass it extends."""
    names = set()
    for klass in cls.__mro__:
        if not dataclasses.is_dataclass(klass):
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
        for node, nxt in zip(body, body[1:], strict=False):
            doc = (
                isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            )
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and doc:
                names.add(node.target.id)
    return names


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_field_has_a_docstring(cls):
    """Every field of a config dataclass is followed by its docstring line."""
    fields = {f.name for f in dataclasses.fields(cls)}
    missing = fields - _documented_fields(cls)
    assert not missing, f"{cls.__name__}: undocumented fields {sorted(missing)}"


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_unknown_options_are_rejected_with_the_valid_ones(algo):
    """An unknown option is a ConfigError that names it and lists the valid options."""
    with pytest.raises(ConfigError, match=r"^horizon_length: .*valid: .*") as info:
        make_config(algo, {"horizon_length": 3})
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("cls", (MpcConfig, CtcPidConfig, CtcPid2dofConfig))
def test_from_dict_rejects_unknown_keys(cls):
    """Config.from_dict refuses keys that are not fields."""
    with pytest.raises(ConfigError, match="colour"):
        cls.from_dict({"colour": "red"})
