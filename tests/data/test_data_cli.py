"""hdcore.cli.data: ``hdconv data registration | essential | sequence`` write their files and reject bad arguments."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hdcore.cli import main


class TestRegistration:
    def test_writes_one_npz_per_split(self, tmp_path, capsys):
        main(["data", "registration", "--split", "train", "--pairs", "1", "--start", "2", "--out", str(tmp_path)])
        with np.load(tmp_path / "train.npz") as data:
            assert data["offsets"][-1] == len(data["labels"]) == len(data["source"]) == len(data["target"])
            assert data["T_target_source"].shape == (1, 4, 4)
            meta = json.loads(str(data["metadata"]))
        assert meta["split"] == "train" and meta["seeds"] == [2, 3]
        assert meta["command"].startswith("hdconv data registration --split train --pairs 1")
        assert "wrote" in capsys.readouterr().out

    def test_unknown_split_exits_naming_the_option(self, tmp_path, capsys):
        with pytest.raises(SystemExit) as error:
            main(["data", "registration", "--split", "val", "--pairs", "1", "--out", str(tmp_path)])
        assert error.value.code == 2
        assert "--split" in capsys.readouterr().err


class TestEssential:
    @pytest.mark.parametrize("pairs", ["0", "-3"])
    def test_pairs_below_one_exit_naming_the_option(self, tmp_path, capsys, pairs):
        with pytest.raises(SystemExit) as error:
            main(["data", "essential", "--split", "test", "--pairs", pairs, "--out", str(tmp_path)])
        assert error.value.code == 2
        assert "--pairs" in capsys.readouterr().err
        assert not any(tmp_path.iterdir())


class TestSequence:
    def test_out_is_required(self, capsys):
        with pytest.raises(SystemExit) as error:
            main(["data", "sequence", "--frames", "2"])
        assert error.value.code == 2
        assert "--out" in capsys.readouterr().err

    def test_missing_dataset_exits(self, capsys):
        with pytest.raises(SystemExit) as error:
            main(["data"])
        assert error.value.code == 2
