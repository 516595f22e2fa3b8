"""The shared registry steps (simgen.pipeline.registry_base) and the registries built on them."""

import pytest

from simgen.errors import UserError
from simgen.pipeline.executors import get_executor
from simgen.pipeline.light_profiles import PROFILES, ProfileKind, register_profile
from simgen.pipeline.registry_base import add_entry, entry_named


def test_add_entry_refuses_a_taken_name_and_keeps_the_first_entry():
    registry = {}
    assert add_entry(registry, "a", 1, "widget") == 1
    with pytest.raises(ValueError, match=r"^widget 'a' is registered twice$"):
        add_entry(registry, "a", 2, "widget")
    assert registry == {"a": 1}


def test_entry_named_lists_the_known_names_in_registration_order():
    registry = {"zeta": 1, "alpha": 2}
    assert entry_named(registry, "alpha", "widget") == 2
    with pytest.raises(ValueError, match=r"^unknown widget 'beta' \(known: zeta, alpha\)$"):
        entry_named(registry, "beta", "widget")
    with pytest.raises(UserError, match=r"^--w: unknown widget 'beta' \(known: zeta, alpha\)$"):
        entry_named(registry, "beta", "widget", UserError, where="--w: ")


def test_unknown_executor_is_a_user_error_naming_the_flag():
    assert get_executor("local").name == "local"
    with pytest.raises(UserError, match=r"^--executor: unknown executor 'nope' \(known: local, ray"):
        get_executor("nope")


def test_a_profile_registered_twice_is_refused():
    with pytest.raises(ValueError, match=r"^lighting profile 'dim' is registered twice$"):
        register_profile(ProfileKind("dim", "again", 1.0, (1.0, 1.0, 1.0), 1.0))
    assert PROFILES["dim"].help == "all lights on at under half strength"
