"""Fitter.fit_person (issue 23): one shared shape over several images of one person."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.evaluation.identity import synthetic_person
from candidefit.evaluation.synthetic import SyntheticConfig, SyntheticGenerator
from candidefit.fit.fitter import Fitter
from candidefit.fit.person import PersonView
from candidefit.fit.schemes import get_scheme
from candidefit.fit.uncertainty import typical_ranges


@pytest.fixture(scope="module")
def ibug(model):
    return get_scheme("ibug68", model)


@pytest.fixture(scope="module")
def fitter(model, ibug):
    return Fitter(model, ibug, contour="fixed")


@pytest.fixture(scope="module")
def generator(model, ibug):
    return SyntheticGenerator(model, ibug, SyntheticConfig(jaw="vertices"))


def shape_error(model, s_true, s) -> float:
    """Mean squared vertex distance (model units²) of the neutral meshes ``v̄ + S·s``."""
    used = model.used_vertices
    d = model.deform(s)[used] - model.deform(s_true)[used]
    return float(np.mean(np.sum(d * d, axis=1)))


def test_the_joint_shape_of_five_views_halves_the_single_view_vertex_error(model, ibug, fitter, generator):
    estimable = fitter.fit(synthetic_person(generator, 0)[1][0][0]).parameters.estimated_shape
    ratios, z = [], []
    for seed in range(8):
        s_true, views = synthetic_person(generator, seed, units=estimable)
        joint = fitter.fit_person(views)
        single = np.mean([shape_error(model, s_true, fitter.fit(lm, image_size=size).parameters.s)
                          for lm, size in views])
        ratios.append(shape_error(model, s_true, joint.shape) / single)
        assert len(joint.results) == 5 and not joint.left_out
        for r in joint.results:  # every view fitted with the shared shape held
            assert r is not None and np.array_equal(r.parameters.s, joint.shape) and r.diagnostics.mse_px2 < 10.0
        se = joint.shape_se[list(estimable)]
        assert np.all(np.isfinite(se)) and np.all(se > 0)
        z.append(np.abs(joint.shape - s_true)[list(estimable)] / se)
    # measured: 0.444 (the mean of the single-view shapes: 0.482)
    assert np.mean(ratios) <= 0.5
    # the SE, camera and expression profiled out, is calibrated: 2 SE hold the error of about 95%
    # of the units (measured: 0.923; the SE conditional on them held only 65-69%)
    coverage = float(np.mean(np.concatenate(z) <= 2))
    assert 0.9 <= coverage <= 0.99
    assert np.isnan(joint.shape_se[[u for u in range(14) if u not in estimable]]).all()


def test_one_view_gives_the_fit_itself(model, ibug, fitter, generator):
    _, views = synthetic_person(generator, 3, n=1)
    (landmarks, size), = views
    one = fitter.fit_person([PersonView(landmarks, size, name="only")])
    alone = fitter.fit(landmarks, image_size=size)
    r = one.results[0]
    assert one.names == ("only",) and one.used == ("only",)
    assert np.array_equal(r.parameters.s, alone.parameters.s) and np.array_equal(r.parameters.a, alone.parameters.a)
    assert np.array_equal(r.camera.matrix, alone.camera.matrix) and r.diagnostics.mse_px2 == alone.diagnostics.mse_px2
    assert np.array_equal(one.shape, alone.parameters.s)


def test_each_result_is_the_fit_with_the_shared_shape_held_from_its_own_fit(model, fitter, generator):
    _, views = synthetic_person(generator, 5, n=3)
    person = fitter.fit_person(views)
    for (landmarks, size), r in zip(views, person.results, strict=True):
        own = fitter.fit(landmarks, image_size=size)
        held = fitter.fit(landmarks, image_size=size, initial=own, fixed_shape=person.shape)
        assert np.array_equal(r.parameters.a, held.parameters.a) and np.array_equal(r.camera.matrix, held.camera.matrix)
        assert r.diagnostics.mse_px2 == held.diagnostics.mse_px2 and r.pose.yaw == held.pose.yaw
        assert [w.code for w in r.warnings] == [w.code for w in held.warnings]


def test_the_shape_steps_normal_equations_are_the_costs_gradient(model, fitter, generator):
    from candidefit.fit.person import _solve, _ViewTerms, shape_step

    _, views = synthetic_person(generator, 2, n=4)
    starts = [_solve(fitter, fitter._problem(lm, size, None, None)) for lm, size in views]
    cols = fitter.setup().free[fitter.setup().free < model.n_shape_units]
    terms = [_ViewTerms(fitter, st, cols, 0.25) for st in starts]
    s0 = np.mean([st.p[cols] for st in starts], axis=0)

    def cost(x):  # the views' Eq. 10 costs by the plain formula: projected landmarks and the prior
        total = 0.0
        for t in terms:
            X, e1, e2 = t._state(x)
            d = t.camera.project(X) - t.f
            total += float(np.vdot(d, d)) + t.lam * t.term.value(e1, e2)
        return total

    g = sum(t.normal_equations(s0)[1] for t in terms)  # Jᵀr: half the cost's gradient
    h = 1e-6
    numeric = [(cost(s0 + h * e) - cost(s0 - h * e)) / (2 * h) for e in np.eye(len(s0))]
    assert np.allclose(numeric, 2 * g, rtol=1e-4, atol=1e-3 * np.abs(g).max())
    costs = [cost(shape_step(terms, s0, steps=k)) for k in range(4)]
    assert costs == sorted(costs, reverse=True) and costs[2] < costs[0] - 10  # measured: 1017.1 -> 1001.9


def test_a_bad_view_is_left_out_and_named(model, ibug, fitter, generator):
    s_true, views = synthetic_person(generator, 1, n=5)
    rng = np.random.default_rng(0)
    idx = ibug.point_indices
    scrambled = views[2][0].copy()
    scrambled[idx] = scrambled[rng.permutation(idx)]  # not a face: the points shuffled
    items = [PersonView(lm, size, name=f"img{k}.jpg") for k, (lm, size) in enumerate(views)]
    items[2] = PersonView(scrambled, views[2][1], name="img2.jpg")
    items.append(PersonView(np.zeros((3, 2)), (640, 480), name="short.jpg"))  # bad input
    with pytest.warns(UserWarning) as record:
        joint = fitter.fit_person(items)
    messages = [str(w.message) for w in record]
    assert "img2.jpg left out of the shared shape: large_reprojection_error, camera_degenerate" in messages
    assert any(m.startswith("short.jpg left out of the shared shape: bad input: 3 landmarks given")
               for m in messages)
    assert set(joint.left_out) == {"img2.jpg", "short.jpg"}  # by name, as used
    assert joint.used == ("img0.jpg", "img1.jpg", "img3.jpg", "img4.jpg")
    assert joint.results[5] is None
    assert "large_reprojection_error" in [w.code for w in joint.results[2].warnings]  # its own fit, reported
    clean = fitter.fit_person([items[k] for k in (0, 1, 3, 4)])
    assert np.array_equal(joint.shape, clean.shape)  # the bad view did not touch the shape


def test_views_of_different_sizes_and_schemes(model, ibug, fitter, generator):
    s_true, views = synthetic_person(generator, 2, n=3)
    ibug49 = get_scheme("ibug49", model)
    lm49 = views[1][0][[i for i in range(17, 68) if i not in (60, 64)]]  # ibug49: the inner points
    small = (views[2][0] * 0.5, (320, 240))  # the same face in an image half the size
    joint = fitter.fit_person([views[0], PersonView(lm49, views[1][1], scheme=ibug49), small])
    assert not joint.left_out and len(joint.results) == 3
    assert joint.results[1].mesh.landmarks.shape == (ibug49.point_indices.size, 2)
    assert joint.results[2].image_size == (320, 240)
    assert all(np.array_equal(r.parameters.s, joint.shape) for r in joint.results)


@pytest.mark.parametrize("kw", [{"method": m} for m in ("A", "A6-WP", "WP-S", "DLT", "DLT-lambda")]
                         + [{"camera": "pinhole"}])
def test_every_method_and_camera_fits_a_person(model, ibug, generator, kw):
    _, views = synthetic_person(generator, 4, n=3)
    person = Fitter(model, ibug, contour="fixed", **kw).fit_person(views)
    assert np.isfinite(person.shape).all() and not person.left_out
    assert all(np.array_equal(r.parameters.s, person.shape) and np.isfinite(r.diagnostics.mse_px2)
               for r in person.results)


def test_no_usable_view_is_an_input_error(fitter):
    with pytest.raises(InputError, match="items must hold at least one view"):
        fitter.fit_person([])
    with pytest.raises(InputError, match="^items must be an iterable of views, got int$") as e:
        fitter.fit_person(5)
    assert e.value.param == "items"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError, match="no view could be fitted: view 0: bad input"):
            fitter.fit_person([np.zeros((3, 2))])


# ------------------------------------------------------------------------------------------
# The MUCT identity transfer (evaluation/identity.py)
# ------------------------------------------------------------------------------------------

def test_identity_transfer_on_three_muct_shots(shared_dir):
    from candidefit.evaluation.identity import VARIANTS, _shots, identity_tables, identity_transfer
    from candidefit.evaluation.muct_data import read_muct

    path = shared_dir / "muct" / "muct68.csv"
    if not path.is_file():
        pytest.skip(f"MUCT landmarks {path} not found")
    shots = _shots(read_muct(path).faces)
    faces = [f for key in list(shots)[:3] for f in shots[key].values()]
    mirrored = [f for f in read_muct(path).faces if f.info.mirrored][:5]  # not counted
    faces += [f for f in read_muct(path).faces if f.info.camera == "a"][-1:]  # a shot of one camera
    out = identity_transfer(faces + mirrored, held=("d", "e"))
    calls: list[tuple] = []  # two workers: the same figures, a progress call per shot
    assert identity_transfer(faces, held=("d", "e"), jobs=2, progress=lambda *a: calls.append(a)) == out
    assert calls == [(1, 3), (2, 3), (3, 3)]
    assert out["shots"] == 3 and out["left_out"] == 0 and set(out["per_camera"]) == {"d", "e"}
    e = out["per_camera"]["e"]
    assert e["faces"] == 3 and out["overall"]["faces"] == 6
    assert e["bound"] == pytest.approx(e["free"] + 0.25 * (e["mean_shape"] - e["free"]))
    assert all(0.5 < e[v] < 30 for v in VARIANTS) and e["free"] < e["mean_shape"]
    assert set(out["targets"]) == {"joint_within_quarter_gap", "joint_below_mean_of_four"}
    (headers, rows), (_, icc_rows) = identity_tables(out).values()
    assert headers[:3] == ["held-out camera", "faces", "joint"] and [r[0] for r in rows] == ["d", "e", "all"]
    subjects = [key[0] for key in list(shots)[:3]]
    assert out["icc"]["subjects"] == sum(subjects.count(x) >= 2 for x in set(subjects))
    assert [r[0] for r in icc_rows] == ["joint, cameras a–d", "single image, camera a"]


def test_identity_transfer_without_whole_shots_is_empty():
    from candidefit.evaluation.identity import identity_transfer

    out = identity_transfer([])
    assert out["shots"] == 0 and out["per_camera"] == {} and out["overall"] == {} and "targets" not in out
    assert out["icc"] == {"joint": None, "single_a": None, "subjects": 0}


# ------------------------------------------------------------------------------------------
def test_views_are_told_apart_by_name_and_a_bad_scheme_leaves_its_view_out(fitter, generator):
    _, views = synthetic_person(generator, 1, n=2)
    (lm, size), (lm1, size1) = views
    gap = lm1.copy()
    gap[36] = np.nan  # a missing point: the view is fitted without it
    items = [PersonView(lm, size, name="img"), PersonView(np.full((68, 2), np.nan), size, name="img"),
             PersonView(lm1, size1, scheme="bogus", name="other"), PersonView(gap, size1, name="gap")]
    with pytest.warns(UserWarning) as record:
        joint = fitter.fit_person(items)
    assert joint.names == ("img", "img (2)", "other", "gap")  # a name given twice told apart
    assert set(joint.left_out) == {"img (2)", "other"} and joint.used == ("img", "gap")
    assert joint.left_out["img (2)"].startswith("bad input: only 0 of the scheme's 50 points with model vertices are "
                                                "given")
    assert joint.left_out["other"].startswith("bad input: scheme must be one of")
    assert [str(w.message).split(":")[0] for w in record] == ["img (2) left out of the shared shape"] + [
        "other left out of the shared shape"]
    with pytest.raises(InputError) as err:  # a tuple holding one view is not a view
        fitter.fit_person([(lm,)])
    assert err.value.param == "items" and err.value.message == (
        "view 0 is a tuple of 1: a view is a PersonView, a tuple (landmarks, image_size) or (landmarks, image_size, "
        "scheme), or the landmarks alone")
    assert joint.results[1] is None and joint.results[2] is None
    assert joint.results[3].mesh.landmark_indices.size == 49 and 36 not in joint.results[3].mesh.landmark_indices
    clean = fitter.fit_person([items[0], items[3]])
    assert np.array_equal(joint.shape, clean.shape)  # the bad views did not touch the shape


# candidefit fit IMAGE... --same-person
# ------------------------------------------------------------------------------------------

def test_cli_same_person_fits_every_photo_with_one_shape(shared_dir, tmp_path, capsys, model):
    import json

    pytest.importorskip("dlib", reason="fit IMAGE detects faces: dlib ('detect' extra)")

    from candidefit.cli.app import main

    photos = [shared_dir / "images" / n for n in ("einstein.jpg", "obama.jpg")]
    if not all(p.is_file() for p in photos):
        pytest.skip("the shared photos are not there")
    assert main(["fit", *map(str, photos), "--same-person", "--json", "-o", str(tmp_path)]) == 0
    d = json.loads(capsys.readouterr().out)
    person = d["same_person"]
    assert person["photos"] == 2 and person["used"] == [str(p) for p in photos] and person["left_out"] == {}
    names = list(model.shape_unit_names)
    assert list(person["shape"]) == list(person["shape_se"]) == names  # by unit name, as every other shape
    assert sum(x is None for x in person["shape_se"].values()) == 1  # the unit ibug68 lacks
    se, ranges = np.array([np.nan if v is None else v for v in person["shape_se"].values()]), typical_ranges(model)
    assert person["undetermined"] == [model.shape_unit_ids[i] for i in range(14) if se[i] > ranges[i]]
    # its shape read back by track --identity
    from candidefit.cli.person import parse_identity

    saved = (tmp_path / Path(d["images"][0]["image"]).stem).with_suffix(".json")
    assert parse_identity(str(saved), 10, True, model)[0].tolist() == list(person["shape"].values())
    for entry in d["images"]:
        saved = json.loads((tmp_path / Path(entry["image"]).stem).with_suffix(".json").read_text())
        assert len(entry["faces"]) == 1 and saved["same_person"] == entry["same_person"] == person  # as the guide says
        assert entry["faces"][0]["shape"] == pytest.approx(person["shape"], abs=1e-12)


def test_cli_same_person_of_one_photo_prints_the_one_photo_object(shared_dir, tmp_path, capsys):
    """As formats.md says for ``fit --json``: one photo, the one-photo object (``same_person`` at its
    top, as in its NAME.json), not ``{"images": [...]}``."""
    import json

    pytest.importorskip("dlib", reason="fit IMAGE detects faces: dlib ('detect' extra)")
    from candidefit.cli.app import main

    photo = shared_dir / "images" / "einstein.jpg"
    assert main(["fit", str(photo), "--same-person", "--json", "-o", str(tmp_path)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert next(iter(d)) == "candidefit_version" and "images" not in d and d["image"] == str(photo)
    assert d["same_person"]["photos"] == 1 and d["same_person"]["used"] == [str(photo)] and len(d["faces"]) == 1
    assert json.loads((tmp_path / "einstein.json").read_text())["same_person"] == d["same_person"]


def test_cli_same_person_photo_without_a_face_is_one_error_line(shared_dir, tmp_path, capsys):
    import json

    pytest.importorskip("dlib", reason="fit IMAGE detects faces: dlib ('detect' extra)")
    cv2 = pytest.importorskip("cv2")
    from candidefit.cli.app import main

    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((200, 240, 3), 128, np.uint8))
    photo = shared_dir / "images" / "obama.jpg"
    assert main(["fit", str(photo), str(blank), "--same-person", "--json", "-o", str(tmp_path / "out")]) == 1
    out, err = capsys.readouterr()
    assert err.splitlines() == [f"candidefit: error: {blank}: no face found (try --upsample 2 or --cnn)"]
    d = json.loads(out)
    assert d["same_person"]["photos"] == 2 and d["same_person"]["used"] == [str(photo)]
    assert d["same_person"]["left_out"] == {str(blank): "no face found"}
    assert json.loads((tmp_path / "out" / "obama.json").read_text())["same_person"] == d["same_person"]
    assert not (tmp_path / "out" / "blank.json").exists()


@pytest.mark.parametrize("extra, message", [
    (["--all-faces"], "--same-person fits one face per photo (the picked one), not --all-faces"),
    (["--landmarks", "x.pts", "--image-size", "640", "480"], "--same-person needs photos (IMAGE...), not --landmarks"),
])
def test_cli_same_person_refuses_what_it_cannot_use(shared_dir, tmp_path, capsys, extra, message):
    from candidefit.cli.app import main

    args = [] if "--landmarks" in extra else [str(shared_dir / "images" / "einstein.jpg")]
    assert main(["fit", *args, "--same-person", *extra, "-o", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"candidefit: error: {message}"]
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------------------------------
# track --identity (photo/tracking.py's identity, cli/person.py's parse_identity)
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def clip(shared_dir):
    path = shared_dir / "videos" / "single_face.mp4"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    pytest.importorskip("dlib")
    return path


@pytest.mark.parametrize("identity, settle, fixed_from", [("joint", 3, 3), ("auto", 2, 6), (None, 3, 3)])
def test_track_fixes_a_joint_shape_after_its_frames(clip, model, tmp_path, identity, settle, fixed_from):
    from candidefit.photo.detect import DlibDetector
    from candidefit.photo.tracking import TrackOptions, track_video

    res = track_video(clip, DlibDetector(upsample=0), tmp_path, model=model,
                      track=TrackOptions(settle_frames=settle, max_frames=8, write_video=False, identity=identity))
    assert [r["shape_fixed"] for r in res.rows] == [False] * fixed_from + [True] * (8 - fixed_from)
    assert res.shape is not None and res.shape.shape == (14,)
    if identity == "joint":  # the joint shape of the first three frames, not their median
        median = np.median([[r[f"shape:{n}"] for n in model.shape_unit_names] for r in res.rows[:3]], axis=0)
        assert not np.allclose(res.shape, median, atol=1e-6)


def test_track_holds_a_given_shape_from_the_first_frame(clip, model, tmp_path):
    from candidefit.photo.detect import DlibDetector
    from candidefit.photo.tracking import TrackOptions, track_video

    shape = np.linspace(-0.2, 0.2, 14)
    res = track_video(clip, DlibDetector(upsample=0), tmp_path, model=model,
                      track=TrackOptions(max_frames=3, write_video=False, identity=shape))
    assert all(r["shape_fixed"] for r in res.rows) and np.array_equal(res.shape, shape)
    doc = json.loads(Path(res.files["json"]).read_text())  # the imposed shape leaves its trace (formats.md)
    assert (doc["detector"], doc["scheme"], doc["detect_scale"], doc["settle_frames"]) == ("dlib", "ibug68", "auto",
                                                                                             None)
    assert doc["identity"] == dict(zip(model.shape_unit_names, shape.tolist(), strict=True))
    for bad in ("median", [1, 2], [np.nan] * 14):  # refused before the output folder is made
        with pytest.raises(InputError, match="identity must be 'joint', 'auto' or 14 finite shape parameters"):
            track_video(clip, DlibDetector(upsample=0), tmp_path / "new", model=model,
                        track=TrackOptions(max_frames=1, identity=bad))
        assert not (tmp_path / "new").exists()


def test_parse_identity(model, tmp_path):
    import json

    from candidefit.cli.person import parse_identity

    assert parse_identity(None, 10, True, model) == (None, 10)
    assert parse_identity("frames:4", 10, True, model) == ("joint", 4)
    fit_json = tmp_path / "face.json"
    fit_json.write_text(json.dumps({"faces": [{"shape": dict(zip(model.shape_unit_names, range(14), strict=True))}]}))
    shape, n = parse_identity(str(fit_json), 10, True, model)
    assert n is None and shape.tolist() == list(range(14))  # no settle frames: held from the first frame
    person = tmp_path / "person.json"
    person.write_text(json.dumps({"images": [], "same_person": {"shape": [0.5] * 14}}))
    assert parse_identity(str(person), 10, True, model)[0].tolist() == [0.5] * 14
    for value, message in [("frames:0", "--identity frames:N needs a whole number N >= 1, got 'frames:0'"),
                           (str(tmp_path / "none.json"), "none.json: --identity must be auto, frames:N or a fit's "
                                                           "JSON file: no such file"),
                           ("Auto", "^Auto: --identity must be auto, frames:N or a fit's JSON file: no such file$"),
                           (str(tmp_path), "is a directory, not a --identity shape file")]:
        with pytest.raises(InputError, match=message):
            parse_identity(value, 10, True, model)
    (tmp_path / "text.json").write_text("not json")
    with pytest.raises(InputError, match=r"--identity: not a JSON shape file \(a candidefit fit's NAME.json\): "
                       "Expecting value"):
        parse_identity(str(tmp_path / "text.json"), 10, True, model)
    (tmp_path / "photo.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    with pytest.raises(InputError) as err:  # a photo given for the shape: said so, not a codec error
        parse_identity(str(tmp_path / "photo.png"), 10, True, model)
    assert str(err.value) == (f"{tmp_path / 'photo.png'}: --identity: not a JSON shape file (a candidefit fit's "
                              "NAME.json): not text")
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(InputError, match="no 14 shape parameters in it"):
        parse_identity(str(tmp_path / "bad.json"), 10, True, model)
    nulled = {**dict.fromkeys(model.shape_unit_names, 0.0), model.shape_unit_names[2]: None}  # a unit null
    (tmp_path / "null.json").write_text(json.dumps({"faces": [{"shape": nulled}]}))
    with pytest.raises(InputError) as err:
        parse_identity(str(tmp_path / "null.json"), 10, True, model)
    assert str(err.value) == f"{tmp_path / 'null.json'}: --identity: shape unit 'Eyes vertical position' is null in it"
    with pytest.raises(InputError, match="--identity holds one shape: drop --no-share-shape"):
        parse_identity("auto", 10, False, model)


def test_settle_frames_that_nothing_uses_is_one_warning_line(model, tmp_path, capsys):
    """``--settle-frames`` with ``--identity FILE``, ``frames:N`` or ``--no-share-shape`` used to be silent."""
    import json

    from candidefit.cli.person import parse_identity

    fit_json = tmp_path / "face.json"
    shape = dict(zip(model.shape_unit_names, np.linspace(-4, 4, 14).tolist(), strict=True))  # plausible: no warning
    fit_json.write_text(json.dumps({"faces": [{"shape": shape}]}))
    for args, returned, why in [
            ((str(fit_json), 5, True), None, "--identity FILE holds its shape from the first frame"),
            (("frames:4", 5, True), 4, "--identity frames:4 fixes the shape from the first 4 frames"),
            ((None, 5, False), None, "--no-share-shape fixes no shape")]:
        assert parse_identity(*args, model)[1] == returned
        assert capsys.readouterr().err == f"candidefit: warning: --settle-frames is ignored: {why}\n"
        parse_identity(args[0], 10, args[2], model)  # the default: not given, no warning
        assert capsys.readouterr().err == ""
    assert parse_identity("auto", 5, True, model) == ("auto", 5) and capsys.readouterr().err == ""
    shape[model.shape_unit_names[0]] = 50.0  # Head height 50: taken, with one warning line naming it
    fit_json.write_text(json.dumps({"faces": [{"shape": shape}]}))
    assert parse_identity(str(fit_json), 10, True, model)[0][0] == 50.0
    assert capsys.readouterr().err == (f"candidefit: warning: {fit_json}: --identity: {model.shape_unit_ids[0]} = "
                                       "+50.00 beyond the plausible |shape| <= 4; every frame is fitted with this "
                                       "shape\n")


def test_track_manifest_records_no_settle_frames_for_a_held_shape(clip, model, tmp_path, capsys):
    import json

    from candidefit.cli.app import main

    fit_json = tmp_path / "face.json"
    fit_json.write_text(json.dumps({"faces": [{"shape": dict(zip(model.shape_unit_names, [0.0] * 14, strict=True))}]}))
    code = main(["track", str(clip), "-o", str(tmp_path / "out"), "--identity", str(fit_json), "--settle-frames", "5",
                 "--max-frames", "1", "--no-video", "--upsample", "0", "--json"])
    cap = capsys.readouterr()
    assert code == 0 and ("candidefit: warning: --settle-frames is ignored: --identity FILE holds its shape from the "
                          "first frame") in cap.err.splitlines()
    assert json.loads(cap.out)["settle_frames"] is None
    assert json.loads((tmp_path / "out" / f"{clip.stem}_track.json").read_text())["settle_frames"] is None


def test_parse_identity_refuses_a_fit_of_another_model(model, tmp_path):
    """As ``view`` refuses it: a face's model_fingerprint, or shape unit names, not the model's."""
    import json

    from candidefit.cli.person import parse_identity

    shape = dict(zip(model.shape_unit_names, [0.1] * 14, strict=True))
    mine, other = model.fingerprint, "0123456789ab" + "0" * 52
    cases = [({"faces": [{"shape": shape, "model_fingerprint": other}]}, "fingerprint 0123456789ab"),
             ({"images": [{"faces": [{"model_fingerprint": other}]}], "same_person": {"shape": [0.1] * 14}},
              "fingerprint 0123456789ab"),
             ({"shape": {**shape, "Extra unit": 0.0}, "model_fingerprint": None}, "it has other shape units .15 shape")]
    for k, (doc, message) in enumerate(cases):
        path = tmp_path / f"other{k}.json"
        path.write_text(json.dumps(doc))
        with pytest.raises(InputError, match=f"--identity: a result of another model.*{message}") as exc:
            parse_identity(str(path), 10, True, model)
        assert exc.value.path == str(path) and mine[:12] in str(exc.value)
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"faces": [{"shape": shape, "model_fingerprint": mine}]}))
    assert parse_identity(str(path), 10, True, model)[0].tolist() == [0.1] * 14


def test_cli_track_identity_file_holds_the_shape_of_a_fit(shared_dir, clip, model, tmp_path, capsys):
    import json

    from candidefit.cli.app import main

    photo = shared_dir / "images" / "obama.jpg"
    assert main(["fit", str(photo), "--json", "-o", str(tmp_path)]) == 0
    shape = json.loads(capsys.readouterr().out)["faces"][0]["shape"]
    assert main(["track", str(clip), "--identity", str(tmp_path / "obama.json"), "--max-frames", "2", "--no-video",
                 "--no-progress", "--json", "-o", str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out)["shape"] == pytest.approx(shape, abs=1e-12)
    assert main(["track", str(clip), "--identity", "frames:x", "-o", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "candidefit: error: --identity frames:N needs a whole number N >= 1, got 'frames:x'"]
    d = json.loads((tmp_path / "obama.json").read_text())
    d["faces"][0]["model_fingerprint"] = "f" * 64  # a fit of another model: refused, as view refuses it
    (tmp_path / "other.json").write_text(json.dumps(d))
    assert main(["track", str(clip), "--identity", str(tmp_path / "other.json"), "-o", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"candidefit: error: {tmp_path / 'other.json'}: --identity: a result of another model (fingerprint "
        f"ffffffffffff, the model's is {model.fingerprint[:12]})"]
    assert not (tmp_path / "o").exists()
    d["faces"] = [json.loads((tmp_path / "obama.json").read_text())["faces"][0]] * 3  # as fit --all-faces writes
    (tmp_path / "three.json").write_text(json.dumps(d))
    assert main(["track", str(clip), "--identity", str(tmp_path / "three.json"), "-o", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"candidefit: error: {tmp_path / 'three.json'}: --identity: it holds 3 faces; give a one-face fit JSON "
        "(fit without --all-faces)"]
    assert not (tmp_path / "o").exists()
