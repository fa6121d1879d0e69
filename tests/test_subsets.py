"""Estimable parameters and the correlation-based subsets U_k."""

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.fit.schemes import get_scheme
from candidefit.fit.subsets import (
    confounded_shape_units,
    correlation_matrix,
    correlation_subsets,
    estimable_columns,
    restrict_rows,
    split_parameters,
)


def _check_valid(subsets, C, lambda_c, k):
    flat = sorted(i for U in subsets for i in U)
    assert flat == list(range(k))  # disjoint and covering
    for U in subsets:
        for i in U:
            for j in U:
                if i != j:
                    assert abs(C[i, j]) < lambda_c


def test_uncorrelated_columns_form_one_subset():
    C = np.eye(4)
    assert correlation_subsets(C, 0.5) == [[0, 1, 2, 3]]


def test_all_correlated_columns_are_each_alone():
    C = np.full((3, 3), 0.9)
    np.fill_diagonal(C, 1.0)
    assert correlation_subsets(C, 0.5) == [[0], [1], [2]]


def test_chain_needs_two_subsets():
    # 0-1, 1-2, 2-3 correlated: a path graph, two colours: {0, 2}, {1, 3}
    C = np.eye(4)
    for i in range(3):
        C[i, i + 1] = C[i + 1, i] = 0.8
    subsets = correlation_subsets(C, 0.5)
    assert subsets == [[0, 2], [1, 3]]


def test_triangle_plus_isolated_needs_three():
    C = np.eye(4)
    for i, j in ((0, 1), (1, 2), (0, 2)):
        C[i, j] = C[j, i] = -0.7  # negative correlation counts by magnitude
    subsets = correlation_subsets(C, 0.5)
    assert len(subsets) == 3
    _check_valid(subsets, C, 0.5, 4)


def test_threshold_is_strict():
    C = np.array([[1.0, 0.5], [0.5, 1.0]])
    assert correlation_subsets(C, 0.5) == [[0], [1]]  # |C| = λ_c is "too correlated"
    assert correlation_subsets(C, 0.51) == [[0, 1]]


def test_lambda_c_out_of_range():
    with pytest.raises(InputError):
        correlation_subsets(np.eye(2), 0.0)
    with pytest.raises(InputError):
        correlation_subsets(np.eye(2), 1.5)


def test_correlation_matrix_known_values_and_constant_column():
    M = np.array([[1.0, 2.0, 1.0, 3.0], [2.0, 4.0, 0.0, 3.0], [3.0, 6.0, 1.0, 3.0]])
    C = correlation_matrix(M)
    assert C[0, 1] == pytest.approx(1.0)
    assert C[0, 2] == pytest.approx(0.0)
    assert C[3, 0] == 1.0 and C[3, 2] == 1.0  # constant column: correlated with all


def test_restrict_rows_and_estimable_columns():
    M = np.zeros((9, 3))  # 3 vertices
    M[3:6, 0] = 1.0  # unit 0 moves vertex 1
    M[6:9, 1] = 1.0  # unit 1 moves vertex 2
    M_I = restrict_rows(M, [0, 1])
    assert M_I.shape == (6, 3)
    assert estimable_columns(M_I).tolist() == [0]


@pytest.mark.parametrize("lambda_c", [0.1, 0.3, 0.5, 0.9])
def test_model_subsets_respect_threshold(model, lambda_c):
    scheme = get_scheme("ibug68", model)
    for M, names in ((model.A, model.animation_unit_names), (model.S, model.shape_unit_names)):
        split = split_parameters(M, scheme.vertex_indices, names, lambda_c)
        local = {u: i for i, u in enumerate(split.estimable)}
        sub_local = [[local[u] for u in U] for U in split.subsets]
        C = correlation_matrix(restrict_rows(M, scheme.vertex_indices)[:, list(split.estimable)])
        _check_valid(sub_local, C, lambda_c, len(split.estimable))


def test_estimable_counts(model):
    scheme = get_scheme("all", model)
    a = split_parameters(model.A, scheme.vertex_indices, model.animation_unit_names)
    s = split_parameters(model.S, scheme.vertex_indices, model.shape_unit_names)
    assert len(a.estimable) == 65 and len(s.estimable) == 14
    ib = get_scheme("ibug68", model)
    a = split_parameters(model.A, ib.vertex_indices, model.animation_unit_names)
    s = split_parameters(model.S, ib.vertex_indices, model.shape_unit_names)
    # every unit that moves a feature-point vertex, and no other
    A_I = restrict_rows(model.A, ib.vertex_indices)
    assert set(a.estimable) == set(np.flatnonzero(np.abs(A_I).sum(0) > 0).tolist())
    assert len(a.estimable) + len(a.non_estimable) == 65
    assert 0 < len(s.estimable) <= 14


def test_full_column_correlation_option(model):
    scheme = get_scheme("ibug68", model)
    full = split_parameters(model.A, scheme.vertex_indices, model.animation_unit_names, 0.3, restricted=False)
    C = correlation_matrix(model.A[:, list(full.estimable)])
    assert full.subsets == tuple(tuple(full.estimable[i] for i in U) for U in correlation_subsets(C, 0.3))
    assert full.subsets != split_parameters(model.A, scheme.vertex_indices, model.animation_unit_names, 0.3).subsets


@pytest.mark.parametrize("value", [0.0, -0.1, 1.0000001, float("nan"), float("inf"), True, "0.3"])
def test_lambda_c_has_one_validation_and_one_range(value):
    """λ_c is checked by one function (check_lambda_c), range (0, 1]: the subsets and the fit
    options refuse the same values with the same message."""
    from candidefit.fit.options import FitOptions
    from candidefit.fit.subsets import check_lambda_c

    with pytest.raises(InputError) as direct:
        check_lambda_c(value)
    with pytest.raises(InputError) as opts:
        FitOptions(lambda_c=value).validated()
    assert direct.value.param == opts.value.param == "lambda_c"
    assert str(direct.value) == str(opts.value)
    if not isinstance(value, (bool, str)):
        with pytest.raises(InputError, match="lambda_c must be in"):
            correlation_subsets(np.eye(2), value)


def test_lambda_c_bounds_are_accepted():
    from candidefit.fit.subsets import check_lambda_c

    assert check_lambda_c(1) == 1.0 and check_lambda_c(1e-9) == 1e-9


def test_confounded_shape_units_are_exact_combinations(model):
    """CANDIDE-3's "Eyebrows vertical position" is 0.1 x (FAP31 + ... + FAP36) on every vertex and
    "Nose, pointing up" 0.05 x FAP63: the pursuit finds exactly those animation units."""
    names = model.animation_unit_names
    everywhere = confounded_shape_units(model.S, model.A)
    assert {model.shape_unit_names[j]: [names[i][:5] for i in ii] for j, ii in everywhere.items()} == {
        "Eyebrows vertical position": ["FAP31", "FAP32", "FAP33", "FAP34", "FAP35", "FAP36"],
        "Nose, pointing up": ["FAP63"]}
    for j, ii in everywhere.items():
        x = np.linalg.lstsq(model.A[:, ii], model.S[:, j], rcond=None)[0]
        assert np.allclose(model.A[:, ii] @ x, model.S[:, j], atol=1e-12)
    ibug = get_scheme("ibug68", model)
    on_rows = confounded_shape_units(ibug.pair_rows(model.S), ibug.pair_rows(model.A))
    assert set(everywhere) < set(on_rows)  # the landmarks' rows confound more (eyes height, mouth position)
