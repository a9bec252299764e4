"""The command files' wiring (``cli/common.py``, each file's ``register``): the app reaches every command.

Cheap checks, no simulation: tests/test_cli.py and the command files' own
tests cover what each command does.
"""

from __future__ import annotations

from conftest import invoke


def test_sweep_rerun_runs_its_file_with_the_apps_run_command(tmp_path, monkeypatch):
    """`sweep rerun` hands the file and folder of the run to `phrikit run`, whose errors stay one line."""
    import phrikit.sweeps.report as report
    from phrikit.experiments import shipped_experiments

    not_a_folder = tmp_path / "a-file"
    not_a_folder.write_text("")
    monkeypatch.setattr(report, "rerun_file", lambda store, run_id, out: (shipped_experiments()["paper_hri"],
                                                                          not_a_folder))
    result = invoke("sweep", "rerun", tmp_path / "sweep.sqlite", "3:RISE")
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    wrote, *errors = [line for line in result.output.splitlines() if line.strip()]
    assert wrote.endswith("paper_hri.yaml; running it"), wrote
    # The run command's own check of --out, on the folder rerun chose: the run got both, and said it once.
    assert len(errors) == 1 and "--out" in errors[0] and str(not_a_folder) in errors[0], errors
