"""Model artifacts are ``.npz`` + JSON, never pickles: a round trip keeps the fitted model's
behaviour, a file naming a class outside the whitelist or an unknown format version is refused
naming the file, and old pickles are read only behind an explicit opt-in."""

from __future__ import annotations

import json
import pickle
import zipfile

import numpy as np
import pytest

from flows import model_store
from flows.artifacts import ALLOW_PICKLE_ENV, load_model, model_path, save_model_atomic
from flows.model_store import ModelFormatError
from ingest.features import TaskStandardizer
from tsc import TransitionStateClustering
from tsc.synthetic import simulate_task


def _demo_matrix(demo) -> np.ndarray:
    arms = demo.arms
    return np.c_[arms["PSM1"]["position"], arms["PSM2"]["position"], arms["PSM1"]["jaw"]][::10]


@pytest.fixture(scope="module")
def fitted():
    demos = simulate_task("suturing", 4, seed=3)
    xs = [_demo_matrix(d) for d in demos]
    scaler = TaskStandardizer.fit(xs[:3], ["a", "b", "c", "d", "e", "f", "g"])
    train = [scaler.transform(x) for x in xs[:3]]
    # the pipeline's clock, so its reference demo goes through the file too
    est = TransitionStateClustering(random_state=0, regime_pca_dims=3,
                                    repeat_clock="aligned").fit(train)
    artifact = {"model": est, "standardizer": scaler.to_dict(), "scaler_object": scaler,
                "task": "suturing", "model_id": "m1", "params": {"rho": 0.8, "nan": float("nan")},
                "procedure_ids": ["p1", "p2", "p3"], "pair": (1, np.float32(2.5)),
                "by_int": {3: "three"}}
    return artifact, scaler.transform(xs[3])


def _segmentation(est, demo):
    seg = est.segment(demo)
    return (seg.transitions.tolist(), seg.segments,
            [(t.frame, t.status, t.cluster, t.regime_from, t.regime_to) for t in
             seg.transition_states])


def test_a_fitted_model_saved_and_loaded_segments_a_new_demo_identically(tmp_path, fitted):
    artifact, new_demo = fitted
    path = save_model_atomic(model_path(tmp_path, "suturing", "m1"), artifact, within=tmp_path)
    assert path.name == "m1.npz" and zipfile.is_zipfile(path)
    loaded = load_model(path)
    est, back = artifact["model"], loaded["model"]
    assert type(back) is TransitionStateClustering
    assert _segmentation(back, new_demo) == _segmentation(est, new_demo)
    assert [t.frame for t in back.transition_states_] == [t.frame for t in est.transition_states_]
    assert back.clusters_[0].state_cov.dtype == est.clusters_[0].state_cov.dtype
    assert back.get_params() == est.get_params()
    np.testing.assert_array_equal(back.clock_reference_, est.clock_reference_)
    assert np.isnan(loaded["params"]["nan"]) and loaded["pair"] == (1, np.float32(2.5))
    assert type(loaded["pair"][1]) is np.float32 and loaded["by_int"] == {3: "three"}
    assert isinstance(loaded["scaler_object"], TaskStandardizer)
    np.testing.assert_array_equal(loaded["scaler_object"].mean, artifact["scaler_object"].mean)


def test_a_valid_file_of_another_model_under_this_models_name_is_refused(tmp_path, fitted):
    artifact, _ = fitted
    path = save_model_atomic(model_path(tmp_path, "suturing", "m2"), artifact, within=tmp_path)
    assert load_model(path)["model_id"] == "m1"  # without an expectation it loads
    with pytest.raises(ModelFormatError, match=rf"model file {path} holds model 'm1', not 'm2'"):
        load_model(path, model_id="m2")
    assert load_model(path, model_id="m1")["model_id"] == "m1"


def test_a_model_file_damaged_inside_is_refused_naming_the_file_whatever_the_damage(
        tmp_path, fitted):
    # Bytes flipped mid-file surface as a bad CRC or a broken compressed stream, only when
    # that member is read: each must be the one ModelFormatError naming the file.
    artifact, _ = fitted
    path = save_model_atomic(model_path(tmp_path, "suturing", "m1"), artifact, within=tmp_path)
    good = path.read_bytes()
    for at in (0.1, 0.2, 0.35, 0.5, 0.65, 0.8):
        i = int(len(good) * at)
        path.write_bytes(good[:i] + bytes(b ^ 0xFF for b in good[i:i + 64]) + good[i + 64:])
        with pytest.raises(ModelFormatError, match=rf"model file {path}"):
            load_model(path, model_id="m1")


def _rewrite_tree(path, edit) -> None:
    """Rewrite the JSON tree of a model file in place (what a tampered file would hold)."""
    with np.load(path, allow_pickle=False) as npz:
        entries = {k: npz[k] for k in npz.files}
    doc = json.loads(entries.pop(model_store.TREE_KEY).tobytes())
    edit(doc)
    tree = np.frombuffer(json.dumps(doc).encode(), np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **{model_store.TREE_KEY: tree}, **entries)


def test_a_file_of_an_unknown_format_version_is_refused_naming_the_file(tmp_path):
    path = save_model_atomic(tmp_path / "m.npz", {"model": [1]})
    _rewrite_tree(path, lambda doc: doc.update(version=99))
    with pytest.raises(ModelFormatError, match=r"m\.npz has format version 99; this "
                                               r"tsc-pipeline reads version 1"):
        load_model(path)


def test_a_class_outside_the_whitelist_is_refused_at_load_and_never_imported(tmp_path):
    path = save_model_atomic(tmp_path / "evil.npz", {"model": {"x": 1}})

    def to_popen(doc):
        doc["root"]["v"][0][1] = {"t": "object", "class": "subprocess.Popen",
                                  "state": {"args": ["touch", str(tmp_path / "pwned")]}}

    _rewrite_tree(path, to_popen)
    with pytest.raises(ModelFormatError, match=r"evil\.npz: class 'subprocess\.Popen' is not "
                                               "one of the model classes"):
        load_model(path)
    assert not (tmp_path / "pwned").exists()


def test_values_the_format_cannot_hold_are_refused_at_save_naming_where(tmp_path):
    with pytest.raises(ModelFormatError, match=r"artifact\['model'\]\[1\]: .*function"):
        save_model_atomic(tmp_path / "m.npz", {"model": [1, lambda: 0]})
    with pytest.raises(ModelFormatError, match="an array of Python objects"):
        save_model_atomic(tmp_path / "m.npz", {"model": np.array([object()])})
    assert not list(tmp_path.iterdir())  # refused before any file was opened


def test_pickle_bytes_under_the_npz_name_are_not_unpickled(tmp_path):
    path = tmp_path / "m.npz"
    path.write_bytes(pickle.dumps({"model": 1}))
    with pytest.raises(ModelFormatError, match=r"m\.npz is not a tsc-pipeline model"):
        load_model(path)


class _Marker:
    """Unpickling this creates a file: the proof that a pickle runs code when loaded."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_an_old_pickle_model_is_read_only_behind_the_opt_in(tmp_path, monkeypatch, fitted):
    marker = tmp_path / "code-ran"
    legacy = tmp_path / "models" / "suturing" / "m1.pkl"
    legacy.parent.mkdir(parents=True)
    legacy.write_bytes(pickle.dumps({"model": fitted[0]["model"], "marker": _Marker(marker)}))
    monkeypatch.delenv(ALLOW_PICKLE_ENV, raising=False)
    # model_path names the .npz; the .pkl beside it is found, and refused without the opt-in
    with pytest.raises(ModelFormatError, match=rf"m1\.pkl is a pickle .* {ALLOW_PICKLE_ENV}=1"):
        load_model(model_path(tmp_path, "suturing", "m1"))
    assert not marker.exists()
    monkeypatch.setenv(ALLOW_PICKLE_ENV, "1")
    art = load_model(model_path(tmp_path, "suturing", "m1"))
    assert isinstance(art["model"], TransitionStateClustering) and marker.exists()


def test_model_path_sanitises_hostile_names_and_stays_in_the_data_root(tmp_path):
    data = tmp_path / "data"
    for task in ("../../../../X/ESC", "sut'uring; DROP TABLE procedures;--", ".."):
        path = model_path(data, task, f"{task}-0123456789abcdef")
        assert path.resolve().is_relative_to(data.resolve())
        assert path.parent.parent == data / "models" and path.suffix == ".npz"
        assert "/" not in path.parent.name and not path.parent.name.startswith(".")
    assert model_path(data, "suturing", "suturing-ab") == data / "models/suturing/suturing-ab.npz"
