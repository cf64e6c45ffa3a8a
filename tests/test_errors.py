"""The CLI's one-line errors: bad input becomes ``<command>: error: <message>``, anything else stays a traceback."""

from __future__ import annotations

import pytest

from spark_gym.errors import DependencyNotInstalled, one_line_errors


def test_user_errors_become_one_line_exits():
    for error in (ValueError("bad seeds"), FileNotFoundError("no such file"), DependencyNotInstalled("pip install x")):
        with pytest.raises(SystemExit) as caught, one_line_errors("spark-gym probe"):
            raise error
        assert str(caught.value) == f"spark-gym probe: error: {error}"


def test_other_errors_pass_through_unless_named():
    with pytest.raises(RuntimeError, match="worker died"), one_line_errors("spark-gym bc"):
        raise RuntimeError("worker died")
    named = one_line_errors("spark-gym demos", also=(RuntimeError,))
    with pytest.raises(SystemExit, match="spark-gym demos: error: worker died"), named:
        raise RuntimeError("worker died")
