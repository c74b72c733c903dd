"""Tests for kiip_drake.station.depth_noise (DepthNoise / DepthNoiseConfig).

Camera: 640x480, fx = fy = 554.4 px, principal point (319.5, 239.5), so with
the default 7.5 cm baseline fx * b = 41.58 px m and a disparity step of 1/8 px.
"""

import dataclasses
import math

import numpy as np
import pytest

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from kiip_drake.station.depth_noise import AddDepthNoise, DepthNoise, DepthNoiseConfig

W, H = 640, 480
FX = 554.4
CX, CY = 319.5, 239.5
PERIOD = 1.0 / 30.0


def camera_info(width=W, height=H):
    return CameraInfo(width, height, FX, FX, CX, CY)


def make_image(depth):
    depth = np.asarray(depth, dtype=np.float32)
    image = ImageDepth32F(depth.shape[1], depth.shape[0])
    image.mutable_data[:, :, 0] = depth
    return image


def run(config, depth, t=0.0, system=None):
    """Builds the system, fixes the input, evaluates the output at time t."""
    if system is None:
        system = DepthNoise(config, camera_info())
    context = system.CreateDefaultContext()
    context.SetTime(t)
    system.get_input_port(0).FixValue(context, make_image(depth))
    out = system.get_output_port(0).Eval(context)
    assert isinstance(out, ImageDepth32F)
    assert (out.width(), out.height()) == (W, H)
    return np.array(out.data[:, :, 0])


def sigma_z(z, a=0.0012, b=0.0019, z0=0.4):
    return a + b * (z - z0) ** 2


def wall(z=1.0):
    return np.full((H, W), z, dtype=np.float32)


QUIET = dict(speckle_prob=0.0)  # speckles are tested on their own


# ---------------------------------------------------------------------------
# Axial noise on a flat, fronto-parallel wall at 1 m.
# sigma_z(1.0) = 0.0012 + 0.0019 * 0.6^2 = 0.001884 m.
# ---------------------------------------------------------------------------


def test_sigma_model_by_hand():
    cfg = DepthNoiseConfig()
    assert cfg.axial_sigma_m(1.0) == pytest.approx(0.001884)
    assert cfg.axial_sigma_m(0.4) == pytest.approx(0.0012)
    assert cfg.axial_sigma_m(2.4) == pytest.approx(0.0012 + 0.0019 * 4.0)


@pytest.mark.parametrize(
    "lateral_and_quantization",
    [False, True],
    ids=["lateral_and_quantization_off", "lateral_and_quantization_on"],
)
def test_flat_wall_residual_std_matches_axial_model(lateral_and_quantization):
    # Off: only axial noise, the residual std should be sigma_z(1.0).
    # On: lateral re-sampling changes nothing on a flat wall, quantization
    # adds about step^2 / 12 with step = z^2 / (fx b) * 1/8 = 3.006 mm at 1 m:
    # sqrt(1.884^2 + 3.006^2 / 12) = 2.075 mm, i.e. +10 %: still within 20 %.
    # Edge and grazing dropouts are on in both cases (a frontal wall has
    # neither); speckle is off.
    if lateral_and_quantization:
        cfg = DepthNoiseConfig(**QUIET)
    else:
        cfg = DepthNoiseConfig(lateral_sigma_px=0.0, disparity_quantization_px=0.0, **QUIET)
    out = run(cfg, wall(1.0))
    assert np.all(np.isfinite(out)) and np.all(out > 0)  # no dropouts at all
    residual = out.astype(np.float64) - 1.0
    expected = sigma_z(1.0)
    std = residual.std()
    assert abs(std / expected - 1.0) < 0.2, (std, expected)
    # Unbiased: |mean| well below sigma / sqrt(n) * 5 (+ float32 rounding).
    assert abs(residual.mean()) < 5 * std / math.sqrt(residual.size) + 1e-6
    if not lateral_and_quantization:
        assert abs(std / expected - 1.0) < 0.02  # tight without quantization


def test_axial_noise_grows_with_depth():
    cfg = DepthNoiseConfig(lateral_sigma_px=0.0, disparity_quantization_px=0.0, **QUIET)
    std3 = (run(cfg, wall(3.0)) - 3.0).std()
    # sigma_z(3.0) = 0.0012 + 0.0019 * 2.6^2 = 0.014044 m
    assert std3 == pytest.approx(0.014044, rel=0.05)


# ---------------------------------------------------------------------------
# Disparity quantization.
# ---------------------------------------------------------------------------


def test_quantization_alone_lands_on_hand_computed_grid():
    # z = 1.0: d = 41.58 px = 332.64 steps -> 333 steps = 41.625 px
    #          -> z = 41.58 / 41.625 = 0.998918918... m
    # z = 2.0: d = 20.79 px = 166.32 steps -> 166 steps = 20.75 px
    #          -> z = 41.58 / 20.75 = 2.003855421... m
    cfg = DepthNoiseConfig(
        axial_a_m=0.0,
        axial_b_per_m=0.0,
        lateral_sigma_px=0.0,
        edge_dropout_prob=0.0,
        speckle_prob=0.0,
    )
    depth = wall(1.0)
    depth[:, W // 2 :] = 2.0
    out = run(cfg, depth)
    np.testing.assert_allclose(out[:, : W // 2], 0.9989189189, rtol=1e-6)
    np.testing.assert_allclose(out[:, W // 2 :], 2.0038554217, rtol=1e-6)


def test_noisy_values_lie_on_the_disparity_grid():
    cfg = DepthNoiseConfig(**QUIET)
    out = run(cfg, wall(1.5))
    z = out[np.isfinite(out) & (out > 0)].astype(np.float64)
    steps = 41.58 / z / 0.125
    np.testing.assert_allclose(steps, np.rint(steps), atol=2e-3)
    # At 1.5 m, noise of sigma_z(1.5) = 3.5 mm spans several 6.8 mm steps.
    assert len(np.unique(np.rint(steps))) >= 3


# ---------------------------------------------------------------------------
# Invalid pixels and the depth range.
# ---------------------------------------------------------------------------


def invalid_test_image():
    depth = wall(1.0)
    depth[100, 100] = 0.0
    depth[200, 300] = np.nan
    depth[300, 400] = np.inf
    depth[10:20, 10:20] = np.inf  # a patch of no-return
    depth[400:410, 500:510] = 0.0  # a patch of too-close
    depth[50, 600] = np.nan
    return depth


@pytest.mark.parametrize("speckle_prob", [0.0005, 1.0])
def test_invalid_pixels_stay_invalid(speckle_prob):
    depth = invalid_test_image()
    out = run(DepthNoiseConfig(speckle_prob=speckle_prob), depth)
    assert not np.any(np.isnan(out))
    assert out[100, 100] == 0.0
    assert out[200, 300] == 0.0
    assert out[50, 600] == 0.0
    assert out[300, 400] == np.inf
    assert np.all(out[10:20, 10:20] == np.inf)
    assert np.all(out[400:410, 500:510] == 0.0)
    # Every valid input pixel ends up in range, 0 or inf; never negative.
    finite = np.isfinite(out)
    assert np.all((out[finite] == 0.0) | ((out[finite] >= 0.5) & (out[finite] <= 9.2)))
    if speckle_prob == 1.0:
        # Every valid pixel was speckled: 0 or uniform in [0.5, 9.2], ~50/50.
        valid = np.isfinite(depth) & (depth > 0)
        zero_fraction = np.mean(out[valid] == 0.0)
        assert 0.45 < zero_fraction < 0.55
        assert np.all(np.isfinite(out[valid]))


def test_negative_and_minus_inf_inputs_become_zero():
    depth = wall(1.0)
    depth[5, 5] = -1.0
    depth[6, 6] = -np.inf
    out = run(DepthNoiseConfig(), depth)
    assert out[5, 5] == 0.0 and out[6, 6] == 0.0


def test_out_of_range_results_are_reported_like_drake():
    cfg = DepthNoiseConfig(lateral_sigma_px=0.0, disparity_quantization_px=0.0, **QUIET)
    # Near: wall at 0.5005 m, sigma_z ~ 1.22 mm -> P(z < 0.5) = P(N < -0.41) = 34 %.
    near = run(cfg, wall(0.5005))
    assert not np.any(np.isinf(near)) and not np.any(np.isnan(near))
    too_close = near == 0.0
    assert 0.25 < too_close.mean() < 0.45
    assert np.all(near[~too_close] >= 0.5)
    # Far: wall at 9.1 m, sigma_z = 0.0012 + 0.0019 * 8.7^2 = 0.1450 m
    # -> P(z > 9.2) = P(N > 0.69) = 24.5 %.
    far = run(cfg, wall(9.1))
    too_far = np.isinf(far)
    assert np.all(far > 0)
    assert 0.2 < too_far.mean() < 0.3
    assert np.all(far[~too_far] <= 9.2)


# ---------------------------------------------------------------------------
# Dropouts: depth discontinuities and grazing angles.
# ---------------------------------------------------------------------------


def step_image(far=1.5):
    depth = wall(1.0)
    depth[:, W // 2 :] = far  # columns 0..319 at 1.0 m, 320..639 at `far`
    return depth


def test_step_edge_drops_out_next_to_the_edge_only():
    out = run(DepthNoiseConfig(**QUIET), step_image(1.5))
    dropped = out == 0.0
    # The pixels on both sides of the 0.5 m jump (columns 319 and 320, 960
    # pixels) drop with probability 0.5 each.
    edge_fraction = dropped[:, W // 2 - 1 : W // 2 + 1].mean()
    assert 0.4 < edge_fraction < 0.6
    # None anywhere else (image border included).
    dropped[:, W // 2 - 1 : W // 2 + 1] = False
    assert not dropped.any()
    assert np.all(np.isfinite(out))


@pytest.mark.parametrize("prob", [0.0, 1.0])
def test_step_edge_dropout_probability_extremes(prob):
    out = run(DepthNoiseConfig(edge_dropout_prob=prob, **QUIET), step_image(1.5))
    dropped = out == 0.0
    assert np.all(dropped[:, W // 2 - 1 : W // 2 + 1] == (prob == 1.0))
    dropped[:, W // 2 - 1 : W // 2 + 1] = False
    assert not dropped.any()


def test_small_step_below_threshold_does_not_drop():
    # 1 cm < edge_jump_m = 2 cm.
    out = run(DepthNoiseConfig(edge_dropout_prob=1.0, **QUIET), step_image(1.01))
    assert not np.any(out == 0.0)


def test_silhouette_against_background_drops_out():
    depth = np.full((H, W), np.inf, dtype=np.float32)
    depth[200:280, 280:360] = 1.0  # an 80x80 px box at 1 m
    out = run(DepthNoiseConfig(edge_dropout_prob=1.0, **QUIET), depth)
    box = out[200:280, 280:360]
    ring = np.ones_like(box, dtype=bool)
    ring[1:-1, 1:-1] = False
    assert np.all(box[ring] == 0.0)  # the 1-px silhouette ring
    assert np.all(box[~ring] > 0.0)
    outside = np.ones((H, W), dtype=bool)
    outside[200:280, 280:360] = False
    assert np.all(out[outside] == np.inf)


def tilted_band(theta_deg, z0=1.0, half_width_px=20):
    """Wall through (0, 0, z0), rotated by theta about the camera's y axis.

    Z = z0 / (1 - x tan(theta)), x = (u - cx) / fx; only the columns within
    half_width_px of cx are filled (|x| <= 0.035), the rest is +inf.
    At theta = 80 deg the angle between ray and normal is 78..82 deg over the
    band (> 75), at 60 deg it is 59..65 deg (< 75).
    """
    depth = np.full((H, W), np.inf, dtype=np.float32)
    u0, u1 = int(CX) - half_width_px + 1, int(CX) + half_width_px + 1  # 300..339
    x = (np.arange(u0, u1) - CX) / FX
    depth[:, u0:u1] = (z0 / (1.0 - x * math.tan(math.radians(theta_deg))))[None, :]
    return depth, u0, u1


@pytest.mark.parametrize("theta_deg, drops", [(0.0, False), (60.0, False), (80.0, True)])
def test_grazing_angle_dropout(theta_deg, drops):
    # edge_dropout_prob = 0 isolates the grazing mechanism.
    cfg = DepthNoiseConfig(edge_dropout_prob=0.0, **QUIET)
    depth, u0, u1 = tilted_band(theta_deg)
    out = run(cfg, depth)
    band = out[:, u0:u1]
    if drops:
        assert np.all(band == 0.0)
    else:
        assert np.all(band > 0.0) and np.all(np.isfinite(band))
    assert np.all(np.isinf(out[:, :u0])) and np.all(np.isinf(out[:, u1:]))


def test_frontal_wall_full_image_has_no_grazing_dropout():
    # Corner rays are 35.8 deg off axis: still below 75 deg.
    out = run(DepthNoiseConfig(**QUIET), wall(2.0))
    assert not np.any(out == 0.0)


def test_speckle_rate():
    # speckle_prob = 1 %: 3072 +- 55 of 307200 pixels, half of them 0, the
    # others uniform in [0.5, 9.2] (only 0.2 % of those land within 10 sigma
    # of 1 m and go unnoticed here).
    cfg = DepthNoiseConfig(speckle_prob=0.01)
    out = run(cfg, wall(1.0))
    speckled = ~(np.abs(out - 1.0) < 10 * sigma_z(1.0))
    assert 0.0093 < speckled.mean() < 0.0107
    assert 0.4 < np.mean(out[speckled] == 0.0) < 0.6


# ---------------------------------------------------------------------------
# Determinism.
# ---------------------------------------------------------------------------


def determinism_image():
    depth = step_image(1.5)
    depth[:40, :] = np.inf
    depth[300:320, 100:140] = 0.0
    return depth


def test_same_time_gives_identical_output():
    system = DepthNoise(DepthNoiseConfig(), camera_info())
    depth = determinism_image()
    a = run(None, depth, t=2 * PERIOD, system=system)
    b = run(None, depth, t=2 * PERIOD, system=system)
    # Same frame index: t = 2.3 periods rounds to k = 2 as well.
    c = run(None, depth, t=2.3 * PERIOD, system=system)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)


def test_next_frame_gives_different_independent_noise():
    cfg = DepthNoiseConfig(lateral_sigma_px=0.0, disparity_quantization_px=0.0, **QUIET)
    system = DepthNoise(cfg, camera_info())
    a = run(None, wall(1.0), t=0.0, system=system) - 1.0
    b = run(None, wall(1.0), t=PERIOD, system=system) - 1.0
    assert np.mean(a != b) > 0.99
    corr = np.corrcoef(a.ravel(), b.ravel())[0, 1]
    assert abs(corr) < 0.02  # ~ 1 / sqrt(307200) = 0.0018 expected


def test_seed_reproducible_and_seed_sensitive():
    depth = determinism_image()
    valid = np.isfinite(depth) & (depth > 0)
    # Full default model: the same seed in a separate system is bit-identical.
    a = run(DepthNoiseConfig(seed=7), depth, t=1.0)
    b = run(DepthNoiseConfig(seed=7), depth, t=1.0)
    np.testing.assert_array_equal(a, b)
    # A different seed changes the output. With 1/8 px quantization two
    # independent draws often land on the same grid value (sigma_z is only
    # ~0.6 grid steps at 1 m), so check sensitivity without quantization,
    # where every valid pixel must differ.
    c = run(DepthNoiseConfig(seed=8), depth, t=1.0)
    assert np.mean(a[valid] != c[valid]) > 0.3
    continuous = dict(disparity_quantization_px=0.0, **QUIET)
    d = run(DepthNoiseConfig(seed=7, **continuous), depth, t=1.0)
    e = run(DepthNoiseConfig(seed=8, **continuous), depth, t=1.0)
    kept = (d > 0) & (e > 0) & valid
    assert np.mean(d[kept] != e[kept]) > 0.99


def test_frame_index():
    system = DepthNoise(DepthNoiseConfig(), camera_info())
    assert system.frame_index(0.0) == 0
    assert system.frame_index(PERIOD) == 1
    assert system.frame_index(10 * PERIOD) == 10
    assert system.frame_index(10.4 * PERIOD) == 10
    assert system.frame_index(10.6 * PERIOD) == 11


def test_apply_matches_output_port_and_leaves_input_alone():
    system = DepthNoise(DepthNoiseConfig(), camera_info())
    depth = determinism_image()
    before = depth.copy()
    via_port = run(None, depth, t=5 * PERIOD, system=system)
    via_apply = system.apply(depth, 5)
    np.testing.assert_array_equal(via_port, via_apply)
    np.testing.assert_array_equal(depth, before)


# ---------------------------------------------------------------------------
# Pass-through, errors, config validation, diagram helper.
# ---------------------------------------------------------------------------


def test_disabled_is_identity():
    depth = invalid_test_image()
    depth[:, 320:] = 1.5
    depth[3, 3] = -1.0
    out = run(DepthNoiseConfig(enabled=False), depth, t=0.7)
    np.testing.assert_array_equal(out, depth)  # NaN compares equal here


def test_wrong_image_size_raises_naming_both_sizes():
    system = DepthNoise(DepthNoiseConfig(), camera_info())
    context = system.CreateDefaultContext()
    system.get_input_port(0).FixValue(context, make_image(np.ones((240, 320))))
    with pytest.raises(ValueError, match=r"320x240.*640x480"):
        system.get_output_port(0).Eval(context)


def test_wrong_image_size_raises_even_when_disabled():
    system = DepthNoise(DepthNoiseConfig(enabled=False), camera_info())
    context = system.CreateDefaultContext()
    system.get_input_port(0).FixValue(context, make_image(np.ones((480, 641))))
    with pytest.raises(ValueError, match=r"641x480.*640x480"):
        system.get_output_port(0).Eval(context)


def test_default_config_is_valid():
    DepthNoiseConfig().validate()


@pytest.mark.parametrize(
    "field, value",
    [
        ("seed", -1),
        ("axial_a_m", -0.001),
        ("axial_b_per_m", -1.0),
        ("lateral_sigma_px", -0.5),
        ("disparity_quantization_px", -0.125),
        ("baseline_m", 0.0),
        ("edge_jump_m", -0.02),
        ("edge_dropout_prob", 1.5),
        ("edge_dropout_prob", -0.1),
        ("grazing_angle_deg", 0.0),
        ("grazing_angle_deg", 120.0),
        ("speckle_prob", -0.0005),
        ("speckle_prob", 2.0),
        ("frame_period_s", 0.0),
        ("min_depth_m", -0.5),
        ("max_depth_m", 0.4),
        ("axial_a_m", float("nan")),
    ],
)
def test_validate_names_the_bad_field_and_value(field, value):
    cfg = dataclasses.replace(DepthNoiseConfig(), **{field: value})
    with pytest.raises(ValueError) as info:
        cfg.validate()
    message = str(info.value)
    assert field in message
    assert repr(value) in message
    with pytest.raises(ValueError, match=field):
        DepthNoise(cfg, camera_info())


def test_ports_and_add_depth_noise():
    builder = DiagramBuilder()
    system = AddDepthNoise(
        builder=builder, config=DepthNoiseConfig(), camera_info=camera_info(), name="head_noise"
    )
    assert isinstance(system, DepthNoise)
    assert system.get_name() == "head_noise"
    assert system.num_input_ports() == 1 and system.num_output_ports() == 1
    assert system.get_input_port(0).get_name() == "depth_image_32f"
    assert system.get_output_port(0).get_name() == "depth_image_32f"
    assert system.depth_image_input.get_index() == system.get_input_port(0).get_index()
    assert system.depth_image_output.get_index() == system.get_output_port(0).get_index()
    builder.ExportInput(system.get_input_port(0), "depth_in")
    builder.ExportOutput(system.get_output_port(0), "depth_out")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    diagram.get_input_port(0).FixValue(context, AbstractValue.Make(make_image(wall(1.0))))
    out = diagram.get_output_port(0).Eval(context)
    assert out.width() == W and out.height() == H


# ---------------------------------------------------------------------------
# Render once per pose: the scene_positions port


class _CountedImage:
    """A depth image source that counts how often it is evaluated (a render)."""

    def __init__(self, depth):
        self.renders = 0
        counter = self

        class Source(LeafSystem):
            def __init__(self):
                super().__init__()
                self.DeclareAbstractOutputPort(
                    "depth", lambda: AbstractValue.Make(make_image(depth)), self._calc,
                    prerequisites_of_calc={self.time_ticket()})

            def _calc(self, context, output):
                counter.renders += 1
                output.set_value(make_image(depth))

        self.system = Source()


def _keyed_noise(depth, config=DepthNoiseConfig(), tolerance=0.0):
    """DepthNoise fed by a counted source, with its scene_positions (2 values) exported."""
    builder = DiagramBuilder()
    source = _CountedImage(depth)
    builder.AddSystem(source.system)
    noise = builder.AddSystem(DepthNoise(config, camera_info(), scene_positions_size=2,
                                         scene_tolerance=tolerance))
    builder.Connect(source.system.get_output_port(), noise.depth_image_input)
    builder.ExportInput(noise.scene_positions_input, "scene_positions")
    builder.ExportOutput(noise.depth_image_output, "depth")
    diagram = builder.Build()
    return diagram, noise, source


def test_unchanged_scene_positions_reuse_the_render_with_fresh_noise():
    depth = wall(1.0)
    depth[200:280, 300:340] = 0.8            # a box in front of the wall: edges, grazing
    diagram, noise, source = _keyed_noise(depth)
    context = diagram.CreateDefaultContext()
    port = diagram.GetInputPort("scene_positions")
    port.FixValue(context, [0.1, 0.2])
    frames = []
    for k in range(3):
        context.SetTime(k * PERIOD)
        frames.append(np.array(diagram.GetOutputPort("depth").Eval(context).data[:, :, 0]))
    assert source.renders == 1                # three frames, one render
    reference = DepthNoise(DepthNoiseConfig(), camera_info())
    for k, frame in enumerate(frames):        # each frame's own noise, as if rendered anew
        np.testing.assert_array_equal(frame, reference.apply(depth, k))
    assert not np.array_equal(frames[0], frames[1])
    # The scene moved (one position changed by one ulp): rendered again.
    port.FixValue(context, [0.1, np.nextafter(0.2, 1.0)])
    context.SetTime(3 * PERIOD)
    diagram.GetOutputPort("depth").Eval(context)
    assert source.renders == 2


def test_with_a_scene_tolerance_positions_within_it_of_the_render_reuse_it():
    diagram, noise, source = _keyed_noise(wall(1.0), tolerance=1e-4)
    context = diagram.CreateDefaultContext()
    port = diagram.GetInputPort("scene_positions")
    # Drifting by 4e-5 per frame: within 1e-4 of the render's positions for frames 0-2, not
    # at frame 3 (1.2e-4 away from frame 0's), which renders again and is the new reference.
    for k, renders in enumerate([1, 1, 1, 2, 2]):
        port.FixValue(context, [0.1 + 4e-5 * k, 0.2])
        context.SetTime(k * PERIOD)
        diagram.GetOutputPort("depth").Eval(context)
        assert source.renders == renders, k


def test_a_scene_tolerance_outside_its_range_is_refused_by_name():
    with pytest.raises(ValueError, match=r"scene_tolerance = 0.01 must be in \[0, 1e-3\]"):
        DepthNoise(DepthNoiseConfig(), camera_info(), scene_positions_size=2,
                   scene_tolerance=0.01)


def test_without_scene_positions_every_frame_is_rendered():
    diagram, noise, source = _keyed_noise(wall(1.0))
    context = diagram.CreateDefaultContext()     # scene_positions left unconnected
    for k in range(3):
        context.SetTime(k * PERIOD)
        diagram.GetOutputPort("depth").Eval(context)
    assert source.renders == 3


def test_apply_between_frames_does_not_corrupt_the_kept_render():
    # apply() on another image overwrites the scratch buffers; the next keyed frame must still
    # come from the kept render's image (it is rendered again).
    depth = wall(1.0)
    diagram, noise, source = _keyed_noise(depth)
    context = diagram.CreateDefaultContext()
    diagram.GetInputPort("scene_positions").FixValue(context, [0.0, 0.0])
    diagram.GetOutputPort("depth").Eval(context)
    noise.apply(wall(3.0), 7)
    context.SetTime(PERIOD)
    frame = np.array(diagram.GetOutputPort("depth").Eval(context).data[:, :, 0])
    np.testing.assert_array_equal(
        frame, DepthNoise(DepthNoiseConfig(), camera_info()).apply(depth, 1))


def test_disabled_noise_with_scene_positions_copies_the_render():
    depth = wall(1.0)
    depth[0, 0] = np.nan
    diagram, noise, source = _keyed_noise(depth, DepthNoiseConfig(enabled=False))
    context = diagram.CreateDefaultContext()
    diagram.GetInputPort("scene_positions").FixValue(context, [0.0, 0.0])
    for k in range(2):
        context.SetTime(k * PERIOD)
        out = np.array(diagram.GetOutputPort("depth").Eval(context).data[:, :, 0])
        np.testing.assert_array_equal(out, depth)
    assert source.renders == 1
