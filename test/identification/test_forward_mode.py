"""Forward-mode (HPN) derivatives against finite differences, torch.func.jacfwd and each other."""

import numpy as np
import pytest
import torch
from torch.func import jacfwd

from aero_sysid.identification.forward_mode import DenseLayers, ForwardModeNetwork, merge_members
from aero_sysid.identification.model import AeroModel, ModelConfig

from model_factories import inputs, random_model, SCALE

ARCHITECTURES = [((32, 64), 'tanh', 1), ((32, 64), 'silu', 3), ((16,), 'softplus', 1),
                 ((8, 16, 8), 'tanh', 2), ((12,), 'silu', 4)]


@pytest.mark.parametrize('hidden,activation,members', ARCHITECTURES)
def test_jacobian_matches_central_differences(hidden, activation, members):
    model = random_model(hidden, activation, members)
    for x in inputs(5):
        _, jac = model.evaluate_one(x)
        fd = np.empty_like(jac)
        for i in range(5):
            h = 1e-5 * SCALE[i]
            dx = np.zeros(5)
            dx[i] = h
            fd[:, i] = (model.predict((x + dx)[None])[0] - model.predict((x - dx)[None])[0]) / (
                2 * h)
        rel = np.abs(jac - fd).max() / np.abs(jac).max()
        assert rel < 1e-5


@pytest.mark.parametrize('hidden,activation,members', ARCHITECTURES)
@pytest.mark.parametrize('linear_path', [True, False])
def test_jacobian_matches_torch_jacfwd_in_float64(hidden, activation, members, linear_path):
    model = random_model(hidden, activation, members, linear_path)
    f = model.torch_function()
    for x in inputs(4, seed=2):
        xt = torch.from_numpy(x)
        y_ref = f(xt).detach().numpy()
        jac_ref = jacfwd(f)(xt).detach().numpy()
        y, jac = model.evaluate_one(x)
        scale = np.abs(jac_ref).max()
        assert np.abs(jac - jac_ref).max() <= 1e-10 * scale
        assert np.abs(y - y_ref).max() <= 1e-10 * np.abs(y_ref).max()


@pytest.mark.parametrize('hidden,activation,members', ARCHITECTURES)
def test_single_sample_path_equals_batched_path(hidden, activation, members):
    model = random_model(hidden, activation, members)
    x = inputs(300, seed=3)                      # more than one chunk of 128
    y, jac = model.evaluate(x)
    assert y.shape == (300, 3) and jac.shape == (300, 3, 5)
    for i in (0, 127, 128, 299):
        y1, j1 = model.evaluate_one(x[i])
        np.testing.assert_allclose(y1, y[i], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(j1, jac[i], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(model.predict(x), y, rtol=1e-12, atol=1e-14)
    small_y, small_j = model.evaluate(x[:10])
    np.testing.assert_array_equal(small_y, model.forward_mode.evaluate(x[:10])[0])
    np.testing.assert_allclose(small_j, jac[:10], rtol=1e-12, atol=1e-14)


def _member(model: AeroModel, m: int) -> AeroModel:
    """Member m of an ensemble model as a model of its own."""
    cfg = model.config
    state = {k: v[m:m + 1] for k, v in model.state_dict().items()}
    single = ModelConfig(cfg.input_names, cfg.output_names, cfg.hidden, cfg.activation,
                         cfg.linear_path, 1, cfg.input_scaler, cfg.output_scaler, cfg.envelope)
    return AeroModel(single, state)


@pytest.mark.parametrize('hidden,activation,members', [((32, 64), 'tanh', 3),
                                                       ((16,), 'silu', 5),
                                                       ((8, 8, 8), 'softplus', 2)])
def test_merged_ensemble_equals_mean_of_members(hidden, activation, members):
    model = random_model(hidden, activation, members, seed=4)
    x = inputs(50, seed=5)
    y, jac = model.evaluate(x)
    parts = [_member(model, m).evaluate(x) for m in range(members)]
    np.testing.assert_allclose(y, np.mean([p[0] for p in parts], axis=0), rtol=1e-12,
                               atol=1e-14)
    np.testing.assert_allclose(jac, np.mean([p[1] for p in parts], axis=0), rtol=1e-12,
                               atol=1e-14)
    y1, j1 = model.evaluate_one(x[0])
    np.testing.assert_allclose(j1, np.mean([p[1][0] for p in parts], axis=0), rtol=1e-12,
                               atol=1e-14)


def _dense_block_diagonal(blocks: np.ndarray) -> np.ndarray:
    k, r, c = blocks.shape
    out = np.zeros((k * r, k * c))
    for i in range(k):
        out[i * r:(i + 1) * r, i * c:(i + 1) * c] = blocks[i]
    return out


def test_merged_ensemble_is_one_block_diagonal_network():
    """The stacked-block evaluation equals a plain network with dense block-diagonal weights."""
    model = random_model((8, 16, 8), 'tanh', 3, seed=6)
    merged = model.forward_mode.layers
    dense = DenseLayers(merged.first_weight, merged.first_bias,
                        tuple(_dense_block_diagonal(w)[None] for w in merged.hidden_weights),
                        merged.hidden_biases, merged.output_weight, merged.output_bias,
                        merged.linear, merged.activation)
    x = inputs(20, seed=7)
    y, jac = ForwardModeNetwork(dense).evaluate(x)
    y_ref, jac_ref = model.evaluate(x)
    np.testing.assert_allclose(y, y_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(jac, jac_ref, rtol=1e-12, atol=1e-14)


def test_merge_refuses_mixed_architectures():
    a = random_model((8,), 'tanh', 1).member_layers()[0]
    b = random_model((9,), 'tanh', 1).member_layers()[0]
    with pytest.raises(ValueError, match='different architectures'):
        merge_members([a, b])


def test_float32_path_agrees_with_float64():
    model = random_model((32, 64), 'tanh', 3)
    x = inputs(500, seed=8)
    y, jac = model.evaluate(x)
    net32 = ForwardModeNetwork(model.forward_mode.layers, dtype=np.float32)
    y32, jac32 = net32.evaluate(x)
    assert y32.dtype == np.float32
    assert np.abs(jac32 - jac).max() < 1e-5 * np.abs(jac).max()
    assert np.abs(y32 - y).max() < 1e-5 * np.abs(y).max()


def test_bad_input_shapes_are_refused():
    model = random_model((8,), 'tanh', 1)
    with pytest.raises(ValueError, match=r'\(N, 5\)'):
        model.evaluate(np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r'\(5,\)'):
        model.evaluate_one(np.zeros(4))
    y, jac = model.evaluate_one([0.1, 0.0, 25.0, 0.0, 0.5])    # list input is converted
    assert y.shape == (3,) and jac.shape == (3, 5)


@pytest.mark.parametrize('hidden,activation,members', ARCHITECTURES)
@pytest.mark.parametrize('chunk,n', [(1, 7), (7, 50), (128, 0), (128, 1), (128, 1000)])
def test_batched_chunks_equal_single_samples(hidden, activation, members, chunk, n):
    """Every chunking (sizes not multiples of the chunk, one sample, none) gives the same rows."""
    model = random_model(hidden, activation, members, seed=9)
    net = ForwardModeNetwork(model.forward_mode.layers, chunk=chunk)
    x = inputs(n, seed=10)
    y, jac = net.evaluate(x)
    assert y.shape == (n, 3) and jac.shape == (n, 3, 5)
    for i in sorted({0, n // 2, n - 1} & set(range(n))):
        y1, j1 = net.evaluate_one(x[i])
        np.testing.assert_allclose(y[i], y1, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(jac[i], j1, rtol=1e-12, atol=1e-14)
    if n > chunk:
        y_one, jac_one = ForwardModeNetwork(model.forward_mode.layers, chunk=n).evaluate(x)
        np.testing.assert_allclose(y, y_one, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(jac, jac_one, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize('hidden,activation,members', ARCHITECTURES)
def test_batched_jacobians_match_jacfwd_in_float64_and_float32(hidden, activation, members):
    """The batched (output-end) path against torch; float32 entry by entry within 1e-5."""
    model = random_model(hidden, activation, members, seed=11)
    x = inputs(300, seed=12)
    f = model.torch_function()
    jac_ref = np.stack([jacfwd(f)(torch.from_numpy(row)).detach().numpy() for row in x])
    with torch.no_grad():
        y_ref = np.stack([f(torch.from_numpy(row)).numpy() for row in x])
    y, jac = model.evaluate(x)
    assert np.abs(jac - jac_ref).max() <= 1e-10 * np.abs(jac_ref).max()
    assert np.abs(y - y_ref).max() <= 1e-10 * np.abs(y_ref).max()
    y32, jac32 = ForwardModeNetwork(model.forward_mode.layers, dtype=np.float32).evaluate(x)
    assert jac32.dtype == np.float32
    assert (np.abs(jac32 - jac_ref).max(axis=0) / np.abs(jac_ref).max(axis=0)).max() < 1e-5
    assert (np.abs(y32 - y_ref).max(axis=0) / np.abs(y_ref).std(axis=0)).max() < 1e-5


@pytest.mark.parametrize('hidden,members,chunk', [((32, 32), 3, 248), ((32, 64), 3, 124),
                                                  ((8,), 1, 256), ((64,), 4, 68)])
def test_default_chunk_keeps_products_on_one_blas_thread(hidden, members, chunk):
    """The chunk times the largest weight block (m·k) stays <= 4·65536.

    32·33 → 248, 64·33 → 124, and for one hidden layer the folded (n_out·n_in, K·h1) block,
    15·256 → 68.
    """
    model = random_model(hidden, 'tanh', members)
    assert model.forward_mode.chunk == chunk
