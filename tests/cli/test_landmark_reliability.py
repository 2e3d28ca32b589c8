"""``probscap landmark-reliability``: tables on stdout, files with --out, one-line errors naming the file."""

import json

import numpy as np
import pytest

from probscap.cli import main
from probscap.core.landmarks import write_landmarks


@pytest.fixture
def observer_args(tmp_path):
    rng = np.random.default_rng(0)
    truth = {lid: rng.normal(size=3) * 40 for lid in "ABCDEF"}
    args = []
    for o in ("ann", "ben", "cas"):
        files = []
        for k in range(3):
            path = tmp_path / f"{o}_{k}.json"
            write_landmarks(path, {lid: p + rng.normal(size=3) * 0.5 for lid, p in truth.items()})
            files.append(str(path))
        args += ["--observer", o, *files]
    return args


def test_tables_are_printed(observer_args, capsys):
    assert main(["landmark-reliability", *observer_args]) == 0
    out = capsys.readouterr().out
    assert "Intra-observer deviations" in out and "Inter-observer deviations" in out
    assert "ICC(A,k)" in out and "| F |" in out
    assert "Observers: ann (3 attempts), ben (3 attempts), cas (3 attempts)" in out


def test_out_writes_markdown_json_and_png(observer_args, tmp_path, capsys):
    out_dir = tmp_path / "report"
    assert main(["landmark-reliability", *observer_args, "--out", str(out_dir)]) == 0
    printed = capsys.readouterr().out
    md = (out_dir / "landmark_reliability.md").read_text()
    assert md in printed
    data = json.loads((out_dir / "landmark_reliability.json").read_text())
    assert data["landmarks"] == list("ABCDEF") and data["icc"]["n_raters"] == 3
    assert (out_dir / "landmark_reliability.png").read_bytes()[:4] == b"\x89PNG"


def test_json_and_options(observer_args, capsys):
    assert main(["landmark-reliability", *observer_args, "--json", "--inter-from", "attempts", "--ddof", "0"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["settings"] == {"ddof": 0, "inter_from": "attempts", "confidence": 0.95}
    assert data["inter_observer"]["landmarks"][0]["n"] == 9


def test_bad_input_is_one_line_naming_the_file(observer_args, tmp_path, capsys):
    bad = tmp_path / "ben_1.json"
    write_landmarks(bad, {"A": [0.0, 0, 0]})
    assert main(["landmark-reliability", *observer_args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "missing 'B'" in err[0]


def test_single_attempt_and_repeated_observer(tmp_path, observer_args, capsys):
    one = observer_args[:3] + observer_args[5:8]  # ann with one file, ben with one file
    assert main(["landmark-reliability", *one]) == 2
    assert "single attempt" in capsys.readouterr().err
    twice = observer_args[:5] + ["--observer", "ann", observer_args[2]]
    assert main(["landmark-reliability", *twice]) == 2
    assert "given twice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["landmark-reliability", "--observer", "ann"])
