"""Defects a fourth new-user trial found through the Python API (/work/notes/trial4_report.md
of the session that fixed them): each test failed before its fix."""

from __future__ import annotations

import numpy as np
import pytest

from candidefit.errors import FitError
from candidefit.evaluation.synthetic import generate_faces
from candidefit.fit.fitter import Fitter
from candidefit.fit.person import PersonView


@pytest.fixture(scope="module")
def pinhole_faces(model):
    """A pinhole-camera Fitter, four synthetic faces and one whose points no pinhole pose puts in
    front of the camera (a FitError, not an InputError: the points themselves are valid)."""
    fitter = Fitter(model, "ibug68", camera="pinhole")
    faces = generate_faces(model, fitter.scheme, 4, seed=0)
    good = [(f.landmarks, f.image_size) for f in faces]
    garbage = faces[0].landmarks + np.random.default_rng(5).normal(0, 60, faces[0].landmarks.shape)
    with pytest.raises(FitError):
        fitter.fit(garbage, image_size=faces[0].image_size)
    return fitter, good, (garbage, faces[0].image_size)


def test_fit_many_names_the_input_whose_fit_failed_and_keeps_the_held_workers(pinhole_faces):
    fitter, good, garbage = pinhole_faces
    with pytest.raises(FitError, match=r"^input 2: pinhole pose estimate"):
        fitter.fit_many([good[0], good[1], garbage, good[2]])
    with fitter.start_workers(2) as pool:
        with pytest.raises(FitError, match=r"^input 1: .* \(and 1 more failed input\)"):
            fitter.fit_many([good[0], garbage, garbage])
        assert pool.running  # a failed fit is the input's, not the workers'
        again = fitter.fit_many(good)
    assert [r.parameters.a.tolist() for r in again] == [fitter.fit(*g).parameters.a.tolist() for g in good]


def test_fit_person_leaves_a_view_whose_fit_failed_out_with_a_warning(pinhole_faces):
    fitter, good, garbage = pinhole_faces
    views = [PersonView(*good[0], name="a"), PersonView(*garbage, name="bad"), PersonView(*good[1], name="b")]
    with pytest.warns(UserWarning, match=r"^bad left out of the shared shape: no fit: pinhole pose estimate"):
        person = fitter.fit_person(views)
    assert list(person.left_out) == ["bad"] and person.results[1] is None
    assert person.results[0] is not None and person.results[2] is not None


def test_the_fitters_of_missing_points_are_dropped_least_recently_used_first(model):
    """A Fitter keeps the restricted Fitters of the last SETUP_CACHE_SIZE sets of missing points;
    a set used again stays (before: all were dropped when the ninth came, so a stream of faces
    cycling through nine occlusion patterns set up every fit anew)."""
    from candidefit.fit import fitter as fitter_module

    fitter = Fitter(model, "ibug68")
    face = generate_faces(model, fitter.scheme, 1, seed=0)[0]
    paired = fitter.scheme.point_indices

    def missing(k: int) -> np.ndarray:
        lm = face.landmarks.copy()
        lm[paired[k]] = np.nan
        return lm

    first = fitter._for_points(missing(0))
    for k in range(1, fitter_module.SETUP_CACHE_SIZE + 3):
        fitter._for_points(missing(k))
        assert fitter._for_points(missing(0)) is first  # used again: kept
    assert len(fitter._restricted) == fitter_module.SETUP_CACHE_SIZE
    assert fitter._for_points(missing(1)) is not None and len(fitter._restricted) == fitter_module.SETUP_CACHE_SIZE


def test_a_cached_colouring_is_a_fresh_networkx_colouring_of_the_graph():
    """The subsets' colourings are shared through a cache keyed by the correlation graph: each
    equals a fresh greedy colouring (fewest colours, first strategy on a tie) of its graph."""
    import networkx as nx

    from candidefit.fit.subsets import _STRATEGIES, correlation_matrix, correlation_subsets

    rng = np.random.default_rng(3)
    for _ in range(5):
        C = correlation_matrix(rng.normal(size=(30, 12)) @ rng.normal(size=(12, 12)))
        G = nx.Graph()
        G.add_nodes_from(range(12))
        G.add_edges_from((i, j) for i in range(12) for j in range(i + 1, 12) if abs(C[i, j]) >= 0.3)
        best = min((nx.greedy_color(G, strategy=s) for s in _STRATEGIES), key=lambda c: max(c.values()))
        classes = sorted((sorted(n for n in best if best[n] == c) for c in set(best.values())), key=lambda g: g[0])
        assert correlation_subsets(C, 0.3) == classes
        assert all(abs(C[i, j]) < 0.3 for U in classes for i in U for j in U if i < j)



def test_a_rejected_warm_start_refits_a_custom_csv_scheme_by_the_scheme_itself(model, shared_dir, tmp_path):
    """A detector whose detections are in a CSV scheme (README "Extending"): the cold refit after a
    rejected warm start looked the scheme up by its name ('mine': not a built-in), so the track
    failed at its first rejected frame; the faces now carry their scheme."""
    pytest.importorskip("cv2")
    from candidefit.fit.options import FitOptions
    from candidefit.fit.scheme_csv import write_scheme_csv
    from candidefit.fit.schemes import ibug68
    from candidefit.io.landmarks import read_landmarks
    from candidefit.photo.detect import Detection, landmarks_box
    from candidefit.photo.imaging import read_image
    from candidefit.photo.warmstart import WarmStartGuard, fit_tracked_frame

    csv = write_scheme_csv(ibug68(), tmp_path / "mine.csv")
    pts = read_landmarks(shared_dir / "images" / "image_0010.pts")
    image = read_image(shared_dir / "images" / "image_0010.png")

    class Still:
        def detect(self, image):
            return [Detection(tuple(landmarks_box(pts)), pts, str(csv), 1.0)]

    class Rejecting(WarmStartGuard):  # every warm start rejected: the cold refit runs
        def rejection(self, face):
            return "rejected by the test"

    guard, options = Rejecting(), FitOptions()
    first, _, _ = fit_tracked_frame(image, Still(), model, options, None, guard)
    fit, warm, reason = fit_tracked_frame(image, Still(), model, options, first.faces[0].result, guard)
    assert (warm, reason) == (False, "rejected by the test")
    assert fit.faces[0].scheme.name == "mine" and fit.faces[0].to_dict()["scheme"] == "mine"
    np.testing.assert_allclose(fit.faces[0].result.parameters.a, first.faces[0].result.parameters.a, atol=1e-9)


def test_a_positional_image_size_and_a_fit_many_triple_get_messages_that_say_what_to_pass(model):
    from candidefit.errors import InputError
    from candidefit.fit.fitting import fit_landmarks

    fitter = Fitter(model, "ibug68")
    face = generate_faces(model, fitter.scheme, 1, seed=0)[0]
    with pytest.raises(InputError, match=r"got tuple \(an image size is passed as image_size=\(width, height\)\)"):
        fit_landmarks(face.landmarks, "ibug68", model, (640, 480))
    with pytest.raises(InputError, match=r"^input 1: a tuple of 3; fit_many takes landmarks or \(landmarks, "
                                         r"image_size\)") as err:
        fitter.fit_many([face.landmarks, (face.landmarks, (640, 480), "ibug68")])
    assert err.value.param == "batch"
