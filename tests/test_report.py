"""``tsc-pipeline report``: the page, its figures and the numbers behind them."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from sample_root import sample_root_copy
from scipy.stats import chi2

import warehouse
from flows.cli import main
from ingest.features import TaskStandardizer
from reports import plots
from reports.report import (
    CLUSTERS_PNG,
    HTML_FILE,
    STATES_PNG,
    TIMELINE_PNG,
    ReportError,
    build_report,
    position_ellipsoids,
    sort_by_skill,
)
from warehouse import reads

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class _Page(HTMLParser):
    """Collects text, image sources and checks that every opened tag is closed in order."""

    VOID = {"meta", "img", "br", "hr", "link", "input"}

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.text: list[str] = []
        self.images: list[str] = []
        self.errors: list[str] = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.images.append(dict(attrs).get("src", ""))
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unexpected </{tag}> (open: {self.stack[-3:]})")
        else:
            self.stack.pop()

    def handle_data(self, data):
        self.text.append(data)


def test_report_writes_a_page_with_every_cluster_and_valid_pngs(tmp_path: Path):
    s = sample_root_copy(tmp_path / "data")
    out = tmp_path / "report"
    page = build_report(s.data_root, s.task, out)
    assert page == out / HTML_FILE
    for name in (STATES_PNG, CLUSTERS_PNG, TIMELINE_PNG):
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, name
    parser = _Page()
    parser.feed(page.read_text(encoding="utf-8"))
    parser.close()
    assert parser.errors == [] and parser.stack == []
    text = " ".join(parser.text)
    assert len(parser.images) == 3
    assert all(src.startswith("data:image/png;base64,") for src in parser.images)  # standalone
    with warehouse.reader(s.data_root) as con:
        clusters = reads.model_clusters(con, s.model_id)
        procs = reads.segmented_procedures(con, s.model_id)
    assert clusters
    for c in clusters:
        assert f"cluster {c['cluster_id']}" in text
    assert s.model_id in text
    assert "(e) Evaluation against the gesture annotations" in text  # the sample is annotated
    assert "TSC-Surgeme" in text and "Notes" not in text  # nothing left out
    assert "in metres as in (a)" in text  # the sample's positions are per procedure
    assert "95 % intervals over these procedures" in text and "n/a" not in text
    assert "Annotated switches found (±1 s), by the gestures they join:" in text
    assert "annotated procedures where it holds one switch" in text
    assert len(procs) == len(s.recordings)


def test_the_reports_evaluation_shows_an_undefined_precision_as_n_a_and_the_switches():
    from reports import report
    from reports.evaluate import ProcedureLabels, evaluate_labels

    t = np.arange(0.0, 30.0, 0.1)
    g = np.where(t < 10, "G1", np.where(t < 20, "G2", "G3")).astype(object)
    nothing = ProcedureLabels("p", t, g, np.full(t.size, -1), np.array([]), [])
    ev = evaluate_labels([nothing], {}, model_id="m", task="suturing", n_tsc_clusters=0)
    page = report._evaluation_html(ev)
    assert "precision n/a" in page and "nan" not in page
    assert ("<tr><td class=l>G1 → G2</td><td>1</td><td>0</td><td>0</td></tr>"
            "<tr><td class=l>G2 → G3</td><td>1</td><td>0</td><td>0</td></tr>") in page


def test_ellipsoids_are_mapped_back_from_the_standardised_space():
    cols = ["psm1_x", "psm1_y", "psm1_z", "psm1_jaw", "psm2_x", "psm2_y", "psm2_z"]
    mean = np.array([0.1, 0.2, 0.3, 1.0, -0.1, -0.2, -0.3])
    scale = np.array([0.01, 0.02, 0.03, 0.5, 0.04, 0.05, 0.06])
    scaler = TaskStandardizer(cols, mean, scale)
    m = np.arange(7, dtype=float)
    a = np.random.default_rng(0).normal(size=(7, 7))
    cov = a @ a.T
    cluster = {"cluster_id": 3, "pruned": False, "state_mean": m.tolist(),
               "state_cov": cov.ravel().tolist()}
    pruned = dict(cluster, cluster_id=4, pruned=True)
    ell = position_ellipsoids([cluster, pruned], scaler, ["PSM1", "PSM2"])
    assert [e.cluster_id for e in ell["PSM2"]] == [3]  # pruned clusters are not drawn
    idx = [4, 5, 6]
    e = ell["PSM2"][0]
    np.testing.assert_allclose(e.mean, m[idx] * scale[idx] + mean[idx])
    np.testing.assert_allclose(e.cov, np.diag(scale[idx]) @ cov[np.ix_(idx, idx)]
                               @ np.diag(scale[idx]))
    with pytest.raises(ReportError, match="state has 7 dims but the model's standardiser has 3"):
        position_ellipsoids([cluster], TaskStandardizer(cols[:3], mean[:3], scale[:3]), ["PSM1"])


def test_positions_standardised_within_each_procedure_get_no_ellipsoid_in_metres():
    cols = ["psm1_x", "psm1_y", "psm1_z", "psm1_jaw"]
    scaler = TaskStandardizer(cols, np.zeros(4), np.ones(4), per_procedure=cols[:3])
    cluster = {"cluster_id": 3, "pruned": False, "state_mean": [2.0, 0.0, 0.0, 0.0],
               "state_cov": np.eye(4).ravel().tolist()}
    assert position_ellipsoids([cluster], scaler, ["PSM1"]) == {}  # 2 sd is not 2 m


def test_the_report_of_a_model_with_per_procedure_positions_draws_ellipsoids_in_metres(
        tmp_path: Path):
    from reports.report import gather

    s = sample_root_copy(tmp_path / "data")
    data = gather(s.data_root, s.task)
    assert data.ellipsoid_source == "positions" and data.notes == []
    for arm, ells in data.ellipsoids.items():
        for e in ells:  # the mean of the cluster's kept transitions' tool-tip positions
            pts = np.array([t["positions"][arm] for t in data.transitions
                            if t["status"] == "kept" and t["cluster_id"] == e.cluster_id])
            np.testing.assert_allclose(e.mean, pts.mean(axis=0))
            assert np.all(np.abs(e.mean) < 0.5)  # metres at a tool tip, not standard units


def test_a_report_whose_model_file_is_gone_says_so_and_draws_the_transitions_ellipsoids(
        tmp_path: Path):
    from flows.artifacts import model_path
    from reports.report import gather

    s = sample_root_copy(tmp_path / "data")
    model_path(s.data_root, s.task, s.model_id).unlink()
    data = gather(s.data_root, s.task)
    assert data.ellipsoid_source == "empirical" and data.ellipsoids
    assert len(data.notes) == 1 and "model artifact unusable" in data.notes[0]


def test_the_ellipsoid_surface_is_the_75_percent_contour():
    mean = np.array([0.01, -0.02, 0.03])
    cov = np.array([[4e-5, 1e-5, 0], [1e-5, 2e-5, 0], [0, 0, 1e-6]])
    X, Y, Z = plots.ellipsoid_surface(mean, cov, 0.75)
    p = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1) - mean
    d2 = np.einsum("ni,ij,nj->n", p, np.linalg.inv(cov), p)
    np.testing.assert_allclose(d2, chi2.ppf(0.75, 3), rtol=1e-9)
    assert plots.confidence_radius(0.75) == pytest.approx(np.sqrt(chi2.ppf(0.75, 3)))
    with pytest.raises(ValueError, match="confidence must be in"):
        plots.confidence_radius(1.5)


def test_procedures_are_sorted_by_skill():
    procs = [{"procedure_id": "a", "skill": "expert", "operator": "x"},
             {"procedure_id": "b", "skill": None, "operator": "x"},
             {"procedure_id": "c", "skill": "novice", "operator": "y"},
             {"procedure_id": "d", "skill": "intermediate", "operator": "x"},
             {"procedure_id": "e", "skill": "novice", "operator": "x"}]
    assert [p["procedure_id"] for p in sort_by_skill(procs)] == ["e", "c", "d", "a", "b"]


def test_plots_reject_mismatched_arrays(tmp_path: Path):
    with pytest.raises(ValueError, match=r"PSM1: positions must have shape \(2, 3\)"):
        plots.plot_transition_states({"PSM1": np.zeros((3, 3))}, ["kept", "pruned"], [0, None],
                                     tmp_path / "x.png")
    with pytest.raises(ValueError, match="at least one procedure"):
        plots.plot_timeline([], tmp_path / "t.png")


def test_cli_report_and_its_errors(tmp_path: Path, capsys):
    s = sample_root_copy(tmp_path / "data")
    out = tmp_path / "r"
    assert main(["report", "--task", s.task, "--data", str(s.data_root), "--out", str(out)]) == 0
    assert (out / HTML_FILE).is_file() and str(out / HTML_FILE) in capsys.readouterr().out
    assert main(["report", "--task", "knot_tying", "--data", str(s.data_root),
                 "--out", str(out)]) == 2
    assert "task 'knot_tying' has no current model" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["report", "--task", s.task, "--data", str(s.data_root), "--out", str(f)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err


def test_a_damaged_lake_file_leaves_its_procedure_out_of_the_report_with_a_note(tmp_path: Path):
    from ingest import lake

    s = sample_root_copy(tmp_path / "data")
    with warehouse.reader(s.data_root) as con:
        pids = sorted(p["procedure_id"] for p in reads.segmented_procedures(con, s.model_id))
    path = lake.kinematics_path(s.data_root, s.task, pids[0])
    path.write_bytes(path.read_bytes()[:100])  # truncated: no Parquet footer
    page = build_report(s.data_root, s.task, tmp_path / "report")
    parser = _Page()
    parser.feed(page.read_text(encoding="utf-8"))
    text = " ".join(parser.text)
    assert f"{pids[0]} left out: ArrowInvalid" in text and "kinematics.parquet" in text
    assert "(e) Evaluation against the gesture annotations" in text  # the others are scored


def test_the_cluster_table_shows_where_each_kept_cluster_holds_one_annotated_switch():
    from reports import report
    from reports.evaluate import ClusterAgreement

    clusters = [{"cluster_id": c, "time_lo_s": float(c), "time_hi_s": c + 1.0,
                 "n_transitions": 4, "n_procedures": 4, "pruned": c == 2} for c in range(3)]
    ev = SimpleNamespace(clusters=[ClusterAgreement(0, 1, 3, 0), ClusterAgreement(1, 4, 0, 0)])
    data = SimpleNamespace(model={"n_procedures": 4}, procedures=[], transitions=[],
                           clusters=clusters, evaluation=ev, stability={})
    page = report._cluster_table(data)
    assert "<td>3 of 4 (75 %)</td>" in page and "<td>0 of 4 (0 %)</td>" in page
    pruned_row = page[page.index("cluster 2"):]
    assert "<td>–</td>" in pruned_row  # the evaluation scores kept clusters only
    data.evaluation = None
    assert "holds one switch" not in report._cluster_table(data)


def test_the_cluster_table_shows_each_kept_clusters_stability_once_assessed(tmp_path: Path):
    from reports.stability import assess_stability

    s = sample_root_copy(tmp_path / "data")
    out = tmp_path / "report"
    assert "<th>stability</th>" not in build_report(s.data_root, s.task, out).read_text()
    assert "<th>cohesion</th>" not in build_report(s.data_root, s.task, out).read_text()
    a = assess_stability(s.data_root, s.task, refits=1)
    page = build_report(s.data_root, s.task, out).read_text(encoding="utf-8")
    assert "<th>stability</th><th>cohesion</th>" in page
    assert "refits of the same procedures with random states 1 keep again within 0.5 s" in page
    for c in a.clusters:
        row = page[page.index(f"cluster {c.cluster_id}</td>"):]
        row = row[:row.index("</tr>")]
        assert f"<td>{c.stability:.2f}</td><td>{c.cohesion:.2f}</td>" in row



def test_a_report_without_a_warehouse_names_it_and_makes_no_output_folder(tmp_path, capsys):
    out = tmp_path / "report_out"
    assert main(["report", "--task", "suturing", "--out", str(out),
                 "--data", str(tmp_path / "no_such_root")]) == 2
    assert f"no warehouse at {tmp_path / 'no_such_root'}" in capsys.readouterr().err
    assert not out.exists()


def test_the_cluster_table_names_the_rule_that_pruned_each_cluster():
    # A cluster the transient merge thinned keeps its fitted support, which can be above rho:
    # the table must not leave "pruned" unexplained beside a support that passes the rule.
    from reports.report import _status_text

    assert _status_text({"pruned": False, "pruned_by": None}) == "kept"
    assert _status_text({"pruned": True, "pruned_by": "rho"}) == "pruned (support under rho)"
    assert _status_text({"pruned": True, "pruned_by": "transient_merge"}) == \
        "pruned (thinned by the transient merge)"
    assert _status_text({"pruned": True}) == "pruned"  # a model stored before pruned_by


def test_every_cluster_id_gets_its_own_colour_in_the_figures_and_the_export():
    # JIGSAWS suturing keeps clusters with ids up to 25: 0 and 20 must not look alike.
    from reports.colors import NO_CLUSTER_HEX, cluster_hex, cluster_rgba

    colours = [cluster_hex(i) for i in range(200)]
    assert len(set(colours)) == 200 and NO_CLUSTER_HEX not in colours
    assert colours[0] == "#1f77b4"  # the first 20 stay matplotlib's tab20, dark shades first
    r, g, b, a = cluster_rgba(21, alpha=0.5)
    assert "#" + "".join(f"{round(255 * c):02x}" for c in (r, g, b)) == colours[21] and a == 0.5
