"""Q-networks: shapes, eval-mode acting, weights over the wire."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from colloidnav.common.agent.network import (
    NETWORKS,
    build_network,
    greedy_actions,
    load_numpy_state_dict,
    q_values,
    state_dict_to_numpy,
)
from colloidnav.common.params import SENSOR_WIDTH

torch.set_num_threads(1)
W = SENSOR_WIDTH


def observations(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    image = (rng.random((n, W, W)) < 0.2).astype(np.uint8)
    goal = rng.uniform(-W, W, size=(n, 2)).astype(np.float32)
    return image, goal


def trained_a_little(name: str) -> torch.nn.Module:
    """A net whose BatchNorm running stats differ from their initial values."""
    torch.manual_seed(0)
    net = build_network(name)
    image, goal = observations(16, seed=1)
    with torch.no_grad():
        net(torch.as_tensor(image), torch.as_tensor(goal))  # train mode: updates stats
    return net


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_both_networks_give_two_q_values_per_observation(name: str) -> None:
    image, goal = observations(5)
    q = q_values(build_network(name), image, goal)
    assert q.shape == (5, 2) and q.dtype == np.float32 and np.isfinite(q).all()
    actions = greedy_actions(build_network(name), image, goal)
    assert actions.shape == (5,) and set(actions) <= {0, 1}


def test_acting_uses_eval_mode_and_leaves_batchnorm_stats_alone() -> None:
    net = trained_a_little("paper")
    before = {k: v.clone() for k, v in net.state_dict().items()}
    image, goal = observations(32, seed=2)
    batched = q_values(net, image, goal)
    assert net.training, "acting must restore the previous mode"
    for key, value in net.state_dict().items():
        assert torch.equal(value, before[key]), f"{key} changed by acting"
    # Eval mode: an observation's Q-values do not depend on the rest of the batch.
    alone = np.concatenate([q_values(net, image[i : i + 1], goal[i : i + 1]) for i in range(4)])
    np.testing.assert_allclose(batched[:4], alone, rtol=1e-5, atol=1e-6)


def test_goal_offset_is_normalised_inside_the_network() -> None:
    net = build_network("paper")
    image, _ = observations(2)
    far = np.array([[W, 0.0], [0.0, -W]], dtype=np.float32)
    near = far / 10
    assert not np.allclose(q_values(net, image, far), q_values(net, image, near))


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_numpy_state_dict_round_trip_restores_outputs(name: str) -> None:
    source = trained_a_little(name)
    arrays = state_dict_to_numpy(source)
    assert all(isinstance(v, np.ndarray) for v in arrays.values())
    if name == "paper":
        assert any(k.endswith("running_mean") for k in arrays)
    torch.manual_seed(123)
    copy = build_network(name)
    load_numpy_state_dict(copy, arrays)
    image, goal = observations(8, seed=3)
    np.testing.assert_array_equal(q_values(copy, image, goal), q_values(source, image, goal))


def test_loading_weights_of_another_architecture_fails() -> None:
    with pytest.raises(RuntimeError):
        load_numpy_state_dict(build_network("strided"), state_dict_to_numpy(build_network("paper")))


def test_unknown_network_name_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="choose one of"):
        build_network("resnet")


def test_fast_ray_draws_the_goal_into_the_image() -> None:
    """The overlay channels: the segment towards the goal and its disc, the same on the
    numba (CPU) and torch (GPU) paths."""
    overlay = build_network("goal-overlay").inputs
    rng = np.random.default_rng(0)
    image = torch.as_tensor((rng.random((200, W, W)) < 0.2).astype(np.uint8))
    goal = torch.as_tensor(rng.uniform(-2 * W, 2 * W, (200, 2)), dtype=torch.float32)
    drawn = overlay(image, goal)
    assert drawn.shape == (200, 3, W, W)
    assert torch.equal(drawn[:, 0], image.float())
    gpu_path = overlay.drawn_by_torch(image, goal)
    assert torch.equal(drawn, gpu_path)
    # A goal 10 a straight ahead: the ray runs along the forward axis from the centre,
    # the disc sits 10 a ahead; one behind the particle draws nothing ahead of it.
    ahead = overlay(image[:1], torch.tensor([[10.0, 0.0]]))[0]
    centre = (W - 1) / 2
    rows = [int(np.floor(centre)), int(np.ceil(centre))]
    cols = np.arange(W) - centre
    ray_cols = np.flatnonzero(ahead[1, rows[0]].numpy())
    assert cols[ray_cols].min() < 1 and 9 < cols[ray_cols].max() < 11
    assert ahead[2, rows[0], int(centre + 10.5)] == 1 and ahead[2].sum() > 4
    behind = overlay(image[:1], torch.tensor([[-10.0, 0.0]]))[0]
    assert behind[1:, :, int(centre + 2) :].sum() == 0
    far = overlay(image[:1], torch.tensor([[40.0, 0.0]]))[0]
    assert far[2].sum() == 0 and far[1, rows[0]].sum() == W // 2 + 1  # from -0.5 a on


def test_the_goal_branch_reads_checkpoints_that_named_it_target_net() -> None:
    source = trained_a_little("goal-overlay")
    old = {k.replace("goal_net.", "target_net."): v for k, v in source.state_dict().items()}
    assert any(k.startswith("target_net.") for k in old)
    copy = build_network("goal-overlay")
    copy.load_state_dict(old)
    image, goal = observations(4, seed=6)
    np.testing.assert_array_equal(q_values(copy, image, goal), q_values(source, image, goal))


def test_bf16_is_float32_where_the_cpu_lacks_fast_bf16_kernels(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import colloidnav.common.agent.qnetwork as qnetwork

    net = trained_a_little("goal-overlay").eval()
    image, goal = (torch.as_tensor(a) for a in observations(8, seed=2))
    with torch.no_grad():
        net.bf16 = False
        fp32 = net(image, goal)
        net.bf16 = True
        monkeypatch.setattr(qnetwork, "FAST_BF16", True)
        autocast = net(image, goal)
        monkeypatch.setattr(qnetwork, "FAST_BF16", False)
        gated = net(image, goal)
    assert not torch.equal(autocast, fp32)  # bf16 really rounds where it is on
    assert torch.equal(gated, fp32)
