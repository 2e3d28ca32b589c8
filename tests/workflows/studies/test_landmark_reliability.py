"""Landmark reliability: eqs. 4.1-4.4 on a hand-worked example, Table 4.2's arithmetic, ICC against pingouin."""

import json

import numpy as np
import pytest

from probscap.core.landmarks import write_landmarks
from probscap.core.landmarks.reliability import (
    LandmarkPrecision,
    PrecisionTable,
    inter_observer_precision,
    intra_observer_precision,
    intraclass_correlation,
    precision_level,
)
from probscap.errors import InputError
from probscap.workflows.studies.landmark_reliability import landmark_reliability, reliability_markdown, save_reliability

# ---------------------------------------------------------------- the hand-worked example
# Observer o places landmark A at m_o + e_o and m_o - e_o, so its mean is m_o
# (eq. 4.1) and both intra distances are |e_o| (eq. 4.2). The observer means
# are g + f_o with sum(f_o) = 0, so the global mean is g (eq. 4.3) and the
# inter distances are |f_o| (eq. 4.4).
G = np.array([10.0, 20.0, 30.0])
E = {"o1": [0.3, 0.4, 0.0], "o2": [0.0, 0.6, 0.8], "o3": [0.2, 0.2, 0.1]}  # |e| = 0.5, 1.0, 0.3
F = {"o1": [0.3, 0.0, 0.4], "o2": [-0.3, 0.0, -0.4], "o3": [0.0, 0.0, 0.0]}  # |f| = 0.5, 0.5, 0
B_OFFSET = np.array([-40.0, 5.0, 12.0])  # landmark B: the same pattern, elsewhere


def example_observers():
    out = {}
    for o in E:
        m = G + np.array(F[o])
        e = np.array(E[o])
        out[o] = [{"B": m + B_OFFSET + s * e, "A": m + s * e} for s in (1, -1)]
    return out


def test_hand_worked_intra_observer_deviations():
    res = landmark_reliability(example_observers())
    assert res.ids == ("B", "A")  # order of the first attempt
    a = res.intra.row("A")
    # |dx| = .3 .3 0 0 .2 .2; |dy| = .4 .4 .6 .6 .2 .2; |dz| = 0 0 .8 .8 .1 .1
    assert a.axis_mean == pytest.approx((1.0 / 6, 0.4, 0.3), abs=1e-12)
    sd = [
        np.std(v, ddof=1)
        for v in ([0.3, 0.3, 0, 0, 0.2, 0.2], [0.4, 0.4, 0.6, 0.6, 0.2, 0.2], [0, 0, 0.8, 0.8, 0.1, 0.1])
    ]
    assert a.axis_sd == pytest.approx(sd, abs=1e-12)
    assert a.combined_error == pytest.approx(np.sqrt(1 / 36 + 0.16 + 0.09), abs=1e-12)
    # distances .5 .5 1 1 .3 .3: mean .6, SD sqrt(.52 / 5), max 1
    assert (a.distance_mean, a.distance_sd, a.distance_max, a.n) == pytest.approx(
        (0.6, np.sqrt(0.104), 1.0, 6), abs=1e-12
    )
    assert a.level == "highly precise"
    b = res.intra.row("B")
    assert b.axis_mean == pytest.approx(a.axis_mean, abs=1e-12) and b.distance_mean == pytest.approx(0.6, abs=1e-12)


def test_hand_worked_inter_observer_deviations():
    res = landmark_reliability(example_observers())
    a = res.inter.row("A")
    # |dx| = .3 .3 0, |dy| = 0, |dz| = .4 .4 0; distances .5 .5 0
    assert a.axis_mean == pytest.approx((0.2, 0.0, 0.8 / 3), abs=1e-12)
    assert a.combined_error == pytest.approx(1.0 / 3, abs=1e-12)
    assert (a.distance_mean, a.distance_sd, a.distance_max, a.n) == pytest.approx(
        (1 / 3, np.sqrt(1 / 12), 0.5, 3), abs=1e-12
    )


def test_inter_from_attempts_measures_every_attempt_against_the_global_mean():
    res = landmark_reliability(example_observers(), inter_from="attempts")
    d = [np.linalg.norm(np.array(F[o]) + s * np.array(E[o])) for o in E for s in (1, -1)]
    a = res.inter.row("A")
    assert a.n == 6
    assert (a.distance_mean, a.distance_max) == pytest.approx((np.mean(d), np.max(d)), abs=1e-12)
    assert res.settings["inter_from"] == "attempts"


def test_population_sd_with_ddof_zero():
    a = landmark_reliability(example_observers(), ddof=0).inter.row("A")
    assert a.distance_sd == pytest.approx(np.std([0.5, 0.5, 0.0]), abs=1e-12)


def test_table_4_2_global_row_is_the_mean_of_the_landmark_rows():
    # Table 4.2, intra-observer columns (mm): mean (SD) in X, Y, Z
    rows = {
        "A": ((0.16, 0.28, 0.29), (0.07, 0.14, 0.32)),
        "B": ((0.34, 0.40, 0.09), (0.13, 0.18, 0.10)),
        "C": ((0.31, 0.49, 0.12), (0.15, 0.22, 0.12)),
        "D": ((0.65, 0.69, 0.12), (0.26, 0.31, 0.14)),
        "E": ((0.12, 0.11, 0.32), (0.06, 0.05, 0.36)),
        "F": ((1.41, 0.30, 0.20), (0.72, 0.16, 0.22)),
    }
    combined = {"A": 0.43, "B": 0.53, "C": 0.59, "D": 0.96, "E": 0.36, "F": 1.46}
    table = PrecisionTable(
        "intra",
        ("x", "y", "z"),
        tuple(
            LandmarkPrecision(
                k, m, s, float(np.sqrt(np.sum(np.square(m)))), 0.0, 0.0, 0.0, 9, precision_level(combined[k])
            )
            for k, (m, s) in rows.items()
        ),
    )
    for r in table.rows:  # E = sqrt(sum of squared axis means) reproduces the table's column
        assert round(r.combined_error, 2) == pytest.approx(combined[r.landmark], abs=0.011)
    g = table.global_row
    assert np.round(g.axis_mean, 2).tolist() == [0.50, 0.38, 0.19]
    assert np.round(g.axis_sd, 2).tolist() == [0.23, 0.18, 0.21]
    assert round(g.combined_error, 2) == 0.72
    assert table.row("F").level == "precise"  # "precisely selected according to intra-observer precision"


def test_precision_levels_of_table_4_1():
    assert [precision_level(x) for x in (0.0, 0.999, 1.0, 1.499, 1.5, 1.999, 2.0, 7.0)] == [
        "highly precise",
        "highly precise",
        "precise",
        "precise",
        "moderately precise",
        "moderately precise",
        "imprecise",
        "imprecise",
    ]
    with pytest.raises(InputError):
        precision_level(float("nan"))


# ---------------------------------------------------------------- ICC
def _pingouin_icc_ak(y):
    pd = pytest.importorskip("pandas")
    pg = pytest.importorskip("pingouin")
    n, k = y.shape
    df = pd.DataFrame({"t": np.repeat(np.arange(n), k), "r": np.tile(np.arange(k), n), "v": y.ravel()})
    old = pg.options.get("round.column.CI95")
    pg.options["round.column.CI95"] = None  # pingouin rounds the CI to 2 decimals by default
    try:
        table = pg.intraclass_corr(df, targets="t", raters="r", ratings="v").set_index("Type")
    finally:
        pg.options["round.column.CI95"] = old
    return table.loc["ICC(A,k)"]


@pytest.mark.filterwarnings("ignore:The inplace keyword")  # pingouin vs pandas, not ours
def test_icc_agrees_with_pingouin_icc2k_on_random_data():
    rng = np.random.default_rng(11)
    for _ in range(25):
        n, k = int(rng.integers(2, 25)), int(rng.integers(2, 6))
        y = (
            rng.normal(size=(n, 1)) * rng.uniform(0.2, 3)
            + rng.normal(size=(1, k)) * rng.uniform(0, 1.5)
            + rng.normal(size=(n, k))
        )
        mine = intraclass_correlation(y)
        ref = _pingouin_icc_ak(y)
        assert mine.value == pytest.approx(ref["ICC"], abs=1e-6)
        assert (mine.ci_low, mine.ci_high) == pytest.approx(tuple(ref["CI95"]), abs=1e-6)
        assert mine.f_value == pytest.approx(ref["F"], rel=1e-6)
        assert mine.p_value == pytest.approx(ref["pval"], abs=1e-6)
        assert (mine.df1, mine.df2) == (ref["df1"], ref["df2"])


def test_icc_interval_covers_the_true_value_about_95_percent_of_the_time():
    # two-way random model: targets sd 1.5, raters sd 0.5, error sd 1; ICC(A,k) with k = 3
    rng = np.random.default_rng(12)
    n, k, st, sr, se = 20, 3, 1.5, 0.5, 1.0
    true = st**2 / (st**2 + (sr**2 + se**2) / k)
    reps = 600
    hits = 0
    for _ in range(reps):
        y = rng.normal(size=(n, 1)) * st + rng.normal(size=(1, k)) * sr + rng.normal(size=(n, k)) * se
        r = intraclass_correlation(y)
        hits += r.ci_low <= true <= r.ci_high
    # Satterthwaite's interval is approximate: allow 4 binomial sd around 0.95
    assert abs(hits / reps - 0.95) < 4 * np.sqrt(0.95 * 0.05 / reps) + 0.01


def test_icc_edge_cases():
    y = np.array([[1.0, 1.0, 1.0], [5.0, 5.0, 5.0], [2.0, 2.0, 2.0]])
    r = intraclass_correlation(y)
    assert (r.value, r.ci_low, r.ci_high, r.p_value) == (1.0, 1.0, 1.0, 0.0)
    json.dumps(r.to_dict(), allow_nan=False)
    with pytest.raises(InputError, match="no variance"):
        intraclass_correlation(np.ones((3, 3)))
    with pytest.raises(InputError, match="n >= 2 targets and k >= 2 raters"):
        intraclass_correlation(np.ones((3, 1)))
    with pytest.raises(InputError, match="finite"):
        intraclass_correlation([[1.0, np.nan], [2.0, 3.0]])
    assert intraclass_correlation(y + np.array([[0.0, 0.1, -0.1]]) + 0.01 * np.eye(3)).label == "excellent"


def test_reliability_icc_uses_the_observer_means():
    res = landmark_reliability(example_observers())
    means = np.stack([[G + F[o] + B_OFFSET, G + F[o]] for o in E])  # (O, L, D) in id order B, A
    expected = intraclass_correlation(means.reshape(3, 6).T)
    assert res.icc.value == pytest.approx(expected.value, abs=1e-12)
    assert res.icc.n_targets == 6 and res.icc.n_raters == 3
    assert res.icc_per_landmark["A"].n_targets == 3


# ---------------------------------------------------------------- files, output and bad input
def write_example(tmp_path):
    files = {}
    for o, attempts in example_observers().items():
        files[o] = []
        for k, pts in enumerate(attempts):
            path = tmp_path / f"{o}_{k + 1}.json"
            write_landmarks(path, pts)
            files[o].append(str(path))
    return files


def test_files_give_the_same_result_and_outputs_are_written(tmp_path):
    files = write_example(tmp_path)
    res = landmark_reliability(files)
    assert res.inter.row("A").combined_error == pytest.approx(1 / 3, abs=1e-12)
    assert res.sources["o2"] == files["o2"]
    d = json.loads(res.to_json())
    assert d["intra_observer"]["landmarks"][1]["landmark"] == "A"
    assert d["icc"]["model"].startswith("ICC(A,k)")
    md = reliability_markdown(res)
    assert "| A | 0.17 (0.14) | 0.40 (0.18) | 0.30 (0.39) | 0.53 | 0.60 (0.32) | 1.00 | highly precise |" in md
    assert "**global mean**" in md and "ICC" in md
    paths = save_reliability(res, tmp_path / "out")
    assert paths["figure"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(paths["json"].read_text()) == d
    assert paths["markdown"].read_text() == md
    assert not list((tmp_path / "out").glob(".*tmp*"))


def test_one_observer_gives_the_intra_table_only(tmp_path):
    files = write_example(tmp_path)
    res = landmark_reliability({"o1": files["o1"]})
    assert res.inter is None and res.icc is None
    assert "Inter-observer" not in reliability_markdown(res)
    json.loads(res.to_json())


def test_different_landmarks_name_the_file_and_the_landmark(tmp_path):
    files = write_example(tmp_path)
    write_landmarks(files["o3"][1], {"A": [1.0, 2, 3], "C": [0.0, 0, 0]})
    with pytest.raises(InputError, match=r"o3_2\.json: landmarks differ from .*o1_1\.json \(missing 'B'; extra 'C'\)"):
        landmark_reliability(files)
    write_landmarks(files["o3"][1], {"A": [1.0, 2, 3]})
    with pytest.raises(InputError, match=r"o3_2\.json.*missing 'B'.*2 landmarks \(B, A\)"):
        landmark_reliability(files)


def test_nan_coordinates_name_the_file_and_the_landmark(tmp_path):
    files = write_example(tmp_path)
    path = files["o2"][0]
    with open(path, "w") as fh:
        fh.write('[{"id": "B", "coordinates": [1, 2, 3]}, {"id": "A", "coordinates": [NaN, 2, 3]}]')
    with pytest.raises(InputError, match=r"o2_1\.json.*landmark 'A'.*finite"):
        landmark_reliability(files)
    with pytest.raises(InputError, match="attempt 1: landmark 'A' must be a finite"):
        landmark_reliability({"x": [{"A": [np.nan, 0, 0]}, {"A": [0, 0, 0]}]})


def test_a_single_attempt_is_refused_with_the_file(tmp_path):
    files = write_example(tmp_path)
    files["o2"] = files["o2"][:1]
    with pytest.raises(InputError, match=r"observer 'o2' has a single attempt \(.*o2_1\.json\).*at least two attempts"):
        landmark_reliability(files)
    with pytest.raises(InputError, match="single attempt"):
        intra_observer_precision([np.zeros((1, 2, 3))], ["A", "B"])


def test_other_bad_input(tmp_path):
    files = write_example(tmp_path)
    write_landmarks(files["o1"][1], {"B": [1.0, 2.0], "A": [1.0, 2.0]})
    with pytest.raises(InputError, match=r"o1_2\.json: landmark 'B' has 2 coordinates, expected 3"):
        landmark_reliability(files)
    with pytest.raises(InputError, match="list of attempts"):
        landmark_reliability({"o1": str(tmp_path / "x.json")})
    with pytest.raises(InputError, match="no such landmark file"):
        landmark_reliability({"o1": [str(tmp_path / "missing.json"), str(tmp_path / "missing.json")]})
    with pytest.raises(InputError, match="inter_from"):
        landmark_reliability(example_observers(), inter_from="observers")
    with pytest.raises(InputError, match="ddof"):
        landmark_reliability(example_observers(), ddof=-1)
    with pytest.raises(InputError, match="names 3 landmarks, the attempts hold 2"):
        intra_observer_precision([np.zeros((2, 2, 3))], ["A", "B", "C"])
    with pytest.raises(InputError, match="at least two observers"):
        inter_observer_precision([np.zeros((2, 2, 3))], ["A", "B"])
