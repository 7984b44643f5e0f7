"""hdcore.cli: one parser with a sub-command per module; handlers exit with the library's message."""

from __future__ import annotations

import pytest

from hdcore.cli import _parser, bench, main
from hdcore.eval.registration_results import METHODS


class TestParser:
    @pytest.mark.parametrize("argv", [["serve", "--port", "1"], ["train", "line", "--dim", "8"],
                                      ["eval", "plane", "--dims", "4"], ["eval", "essential", "--pairs", "2"],
                                      ["bench", "engine", "--quick"], ["bench"]])
    def test_every_command_has_a_handler(self, argv):
        assert callable(_parser().parse_args(argv).run)

    def test_eval_registration_takes_the_evaluation_options(self):
        args = _parser().parse_args(["eval", "registration", "--checkpoints", "", "--pairs", "3", "--methods",
                                     "fpfh_fgr", "--limit", "fpfh_fgr=1"])
        assert (args.task, args.checkpoints, args.pairs, args.methods, args.limit) == (
            "registration", "", 3, ["fpfh_fgr"], ["fpfh_fgr=1"])
        assert _parser().parse_args(["eval", "registration"]).methods == list(METHODS)

    @pytest.mark.parametrize("flag", ["--hard-fraction", "--wide-fraction"])
    def test_data_fractions_outside_zero_one_are_usage_errors(self, flag, capsys):
        with pytest.raises(SystemExit) as exited:
            _parser().parse_args(["data", "essential", "--split", "train", "--pairs", "1", flag, "1.5"])
        assert exited.value.code == 2
        assert f"{flag}: must be in [0, 1], got 1.5" in capsys.readouterr().err
        assert _parser().parse_args(["data", "essential", "--split", "train", "--pairs", "1", flag, "0.25"])

    def test_task_options_do_not_leak_across_tasks(self):
        with pytest.raises(SystemExit):
            _parser().parse_args(["eval", "registration", "--dims", "4"])


class TestHandlers:
    def test_missing_training_data_exits_naming_the_command_that_writes_it(self, tmp_path):
        with pytest.raises(SystemExit, match="no training data at .*hdconv data registration"):
            main(["train", "registration", "--data", str(tmp_path)])

    def test_line_training_needs_a_dimension(self):
        with pytest.raises(SystemExit, match="--dim"):
            main(["train", "line"])

    def test_bench_engine_writes_its_json(self, tmp_path, monkeypatch, capsys):
        rows = [{"case": "D=3 tiny", "n": 10, "pairs": 30, "kernel_map_s": 1e-3, "forward_s": 1e-3,
                 "forward_backward_s": 2e-3, "gflops": 1.0, "torch_mm_gflops": 2.0, "lookup": {}}]
        monkeypatch.setattr(bench, "engine_rows", lambda repeats, quick: iter(rows))
        main(["bench", "engine", "--threads", "1", "--out", str(tmp_path / "engine.json")])
        assert '"case": "D=3 tiny"' in (tmp_path / "engine.json").read_text()
        assert "D=3 tiny" in capsys.readouterr().out


def test_eval_essential_compares_every_nearest_neighbour_net_and_the_image_default(tmp_path):
    from hdcore.cli.eval import _essential_checkpoints

    (tmp_path / "baselines").mkdir()
    names = ["essential", "essential-sc", "essential-sc-wide", "essential-nn-sc", "essential-mnn-sc-hybrid",
             "registration", "baselines/essential-yi", "baselines/essential-mnn-yi"]
    for name in names:
        (tmp_path / f"{name}.json").write_text("{}")
    found = [p.relative_to(tmp_path).with_suffix("").as_posix() for p in _essential_checkpoints(tmp_path)]
    assert found == ["essential", "essential-sc", "essential-sc-wide", "baselines/essential-yi", "essential-nn-sc",
                     "essential-mnn-sc-hybrid", "baselines/essential-mnn-yi"]
