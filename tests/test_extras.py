"""What only the application uses is an extra: refused by name, with its install command.

The library (tasks, rollouts, planner, closed loop) imports none of them
(tests/test_architecture.py); here each entry point that needs one says which extra to install
when it is missing, in one line, before any work.
"""

from __future__ import annotations

import sys

import pytest

from mjx_mppi import ConfigError
from mjx_mppi._errors import MissingExtraError, require_extra


def test_require_extra_names_the_purpose_and_the_install_command():
    with pytest.raises(
        MissingExtraError,
        match=r"the thing needs no_such_module_x, which is not installed: "
        r"pip install 'mjx-mppi\[qp\]'",
    ):
        require_extra("no_such_module_x.sub", "qp", "the thing")
    assert require_extra("json", "qp", "json") is sys.modules["json"]
    assert issubclass(MissingExtraError, ConfigError) and issubclass(MissingExtraError, ImportError)


def test_a_missing_extra_is_refused_by_the_recording_package_and_the_qp(monkeypatch):
    import mjx_mppi.recording as recording
    from mjx_mppi.baselines import _baselines as baselines

    monkeypatch.delattr(recording, "Recorder", raising=False)  # not resolved yet
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun now fails as if not installed
    with pytest.raises(
        MissingExtraError, match=r"mjx_mppi.recording.Recorder needs rerun.*mjx-mppi\[record\]"
    ):
        recording.Recorder  # noqa: B018
    monkeypatch.setitem(sys.modules, "cvxpy", None)
    with pytest.raises(MissingExtraError, match=r"the QP reference .* needs cvxpy.*mjx-mppi\[qp\]"):
        baselines.solve_qp(None)


@pytest.mark.parametrize(
    "missing, argv",
    [
        ({"tqdm"}, ["plan", "double_integrator"]),
        ({"cvxpy", "tqdm"}, ["mpc", "dubins_car"]),
        ({"rerun"}, ["plan", "double_integrator", "--record", "out.rrd"]),
    ],
)
def test_the_command_refuses_a_missing_extra_in_one_line(
    missing, argv, monkeypatch, capsys, tmp_path
):
    from mjx_mppi.cli import _setup
    from mjx_mppi.cli._main import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(_setup, "has_module", lambda name: name not in missing)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    names = ", ".join(sorted(missing, key=["tqdm", "cvxpy", "rerun"].index))
    assert err == (
        f"mjx-mppi: error: the mjx-mppi command needs {names}, which "
        f"{'is' if len(missing) == 1 else 'are'} "
        "not installed: pip install 'mjx-mppi[cli]'"
    )
    assert list(tmp_path.iterdir()) == []  # nothing written
