"""The writing side of the demo format moved to spark_gym.demos.writer; its old import path still works, warned."""

from __future__ import annotations

import importlib

import pytest

from spark_gym.demos import writer


@pytest.mark.parametrize("name", writer.__all__)
def test_a_moved_name_is_the_same_object_from_the_old_path_with_a_deprecation_warning(name):
    storage = importlib.import_module("spark_gym.demos.storage")
    with pytest.warns(DeprecationWarning, match=rf"storage\.{name} moved to spark_gym\.demos\.writer"):
        assert getattr(storage, name) is getattr(writer, name)


def test_the_old_from_import_of_demo_writer_still_works():
    with pytest.warns(DeprecationWarning, match="spark_gym.demos.writer"):
        from spark_gym.demos.storage import DemoWriter
    assert DemoWriter is writer.DemoWriter


def test_other_missing_names_still_raise_attribute_error():
    storage = importlib.import_module("spark_gym.demos.storage")
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        storage.nothing_here  # noqa: B018
