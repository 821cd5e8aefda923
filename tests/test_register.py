"""Frame registration: known magnification changes (simulated) and the real pcb stack."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from modar.register import (
    Registration,
    estimate_ecc,
    from_scales,
    optics_scales,
    reference_truth,
    register_stack,
    scale_matrix,
    warp,
)
from modar.simulate import breathing_scale, render_scene, simulate_stack

# Beside the checkout (../shared), or where this machine keeps it (CI clones elsewhere).
PCB = next(
    (
        p
        for p in (
            Path(__file__).resolve().parents[2] / "shared" / "data" / "focus-stack-pcb",
            Path("/work/shared/data/focus-stack-pcb"),
        )
        if p.is_dir()
    ),
    Path(__file__).resolve().parents[2] / "shared" / "data" / "focus-stack-pcb",
)


@pytest.fixture(scope="module")
def breathing_stack():
    scene = render_scene("relief", width=160, height=120, seed=2, texture="stone")
    return simulate_stack(scene, n_planes=8, n_layers=24, seed=3, liquid_lens_offset_mm=20.0)


def test_simulated_breathing_is_recorded_and_read_back(breathing_stack):
    mags = optics_scales(breathing_stack)
    lens = breathing_stack.calibration.lens()
    expected = [breathing_scale(lens.tunable_dpt(f.value), 20.0) for f in breathing_stack.frames]
    np.testing.assert_allclose(mags, expected)
    assert abs(mags[0] / mags[-1] - 1) > 0.01  # the test needs a visible change


def test_ecc_recovers_the_known_scale_change(breathing_stack):
    mags = optics_scales(breathing_stack)
    reg = estimate_ecc(breathing_stack.iter_images(), reference=0)
    # ~3 % of scale change over the sweep, recovered to 0.2 % (0.15 px at the image border):
    # ECC between differently focused frames is slightly biased by the blur.
    np.testing.assert_allclose(reg.scales, mags / mags[0], atol=2e-3)
    assert abs(mags[-1] / mags[0] - 1) > 0.03
    assert (
        np.abs(
            reg.shifts_px
            - np.array([m[:, 2] for m in from_scales(mags, breathing_stack.shape).matrices])
        ).max()
        < 0.3
    )
    started = estimate_ecc(breathing_stack.iter_images(), init_scales=mags, reference=0)
    np.testing.assert_allclose(started.scales, mags / mags[0], atol=2e-3)
    assert started.method == "optics+ecc" and np.nanmin(started.correlations) > 0.8


def test_registration_undoes_the_scale_and_the_truth_follows_the_reference(breathing_stack):
    reg = register_stack(breathing_stack, "optics")
    assert reg is not None and reg.reference == len(breathing_stack) // 2
    a, b = breathing_stack.image(0), breathing_stack.image(len(breathing_stack) - 1)
    before = np.abs(cv2.GaussianBlur(a, (0, 0), 3).astype(float) - cv2.GaussianBlur(b, (0, 0), 3))[
        20:-20, 20:-20
    ].mean()
    wa, wb = warp(a, reg.matrices[0]), warp(b, reg.matrices[-1])
    after = np.abs(cv2.GaussianBlur(wa, (0, 0), 3).astype(float) - cv2.GaussianBlur(wb, (0, 0), 3))[
        20:-20, 20:-20
    ].mean()
    assert after < 0.7 * before
    truth = breathing_stack.ground_truth()
    moved = reference_truth(truth, breathing_stack, reg)
    s = breathing_stack.frames[reg.reference].meta["magnification"]
    h, w = truth.shape
    # The reference pixel at the corner shows the scale-1 point pulled towards the centre by 1/s.
    y, x = 5, 5
    src = (np.array([x, y]) - [(w - 1) / 2, (h - 1) / 2]) / s + [(w - 1) / 2, (h - 1) / 2]
    assert moved[y, x] == truth[int(round(src[1])), int(round(src[0]))]
    assert reference_truth(truth, breathing_stack, None) is truth


def test_scale_matrix_and_modes():
    M = scale_matrix(2.0, (11, 21))
    assert np.allclose(M @ [10, 5, 1], [10, 5])  # the centre stays
    assert (
        register_stack(
            simulate_stack(render_scene("steps", width=32, height=16), n_planes=3, n_layers=4),
            "optics",
        )
        is None
    )
    with pytest.raises(ValueError, match="registration"):
        register_stack(None, "magic")
    r = Registration([np.array([[1.0, 0, 0], [0, 1.0, 0]])] * 2, 0, "optics")
    assert r.is_identity() and r.to_json()["scales"] == [1.0, 1.0]


@pytest.mark.skipif(not PCB.is_dir(), reason="../shared/data/focus-stack-pcb is not present")
def test_real_pcb_stack_registers_with_a_steady_scale_change():
    files = sorted(PCB.glob("pcb_*.jpg"))
    frames = [
        cv2.resize(cv2.imread(str(f))[:, :, ::-1], (512, 384), interpolation=cv2.INTER_AREA)
        for f in files
    ]
    reg = estimate_ecc(frames, max_size=512)
    s = reg.scales
    assert np.nanmin(reg.correlations[1:]) > 0.9
    assert (
        np.all(np.diff(s) < 0) and 1.02 < s[0] / s[-1] < 1.06
    )  # the frames shrink steadily, ~4 % overall

    # Registered, neighbouring frames agree better (compared blurred: their focus differs).
    def diff(a, b):
        return np.abs(
            cv2.GaussianBlur(a, (0, 0), 2).astype(float) - cv2.GaussianBlur(b, (0, 0), 2)
        )[20:-20, 20:-20].mean()

    raw = diff(frames[0], frames[-1])
    aligned = diff(warp(frames[0], reg.matrices[0]), warp(frames[-1], reg.matrices[-1]))
    assert aligned < 0.8 * raw
