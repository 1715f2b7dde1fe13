"""The pipeline gives what it gave when the reference was recorded.

``tests/fixtures/pipeline_reference.json`` holds the outputs of ``d2gslam run`` on three
sequences: the 64x48 synthetic mover sequence (seed 1, 30 frames), the 64x48 static demo sequence
(seed 0, 60 frames, no movers) and the real TUM clip at ``--scale 0.1``, each with the step counts
of ``OPTIONS``. It was recorded at 06e961a (before the pipeline became stage objects, which kept
it bit for bit), again when the motion masks became evidence-based and again when the evidence
learnt of gone surfaces (and surface normals became one-sided), and again when pixels seen behind
the map stopped counting as able to show evidence and the background a mover uncovers stopped
being carried, and again when pixels still on a gone surface became evidence, evidence came to
count only in 3 x 3 blocks and surfaces with enough of it came to seed the growth, and again
when pixels a few centimetres off the map's render stopped counting against motion
(``separation.agree_margin``), and again when revision came to carry masks back only onto the
same points, by surfaces too, and only what had evidence in its frame (the synthetic mover run:
ATE 4.66 -> 4.15 cm, final mask IoU 0.942 -> 0.941; the other two unchanged bit for bit), the
last change that meant to change results (``git log
tests/fixtures/pipeline_reference.json`` names the commit). It was recorded once more when
metrics.json gained ``tracking_init``, ``tracking_recovered_frames`` and
``tracking_iterations_mean``, every other value unchanged bit for bit, and again when the
Gauss-Newton tracker (aligned to the latest keyframe, with the prealignment before separation)
became the default, which changed every run's trajectory and with it its masks and maps, and
again when the optimisation loops stopped reading back from the device (fused Adam skipping a
step on the device, the SSIM's five moments filtered in one pass, the spatial term's neighbour
sum gathered with ``index_select``): trajectories and masks unchanged, map sizes and render
scores changed in the last digits (the synthetic mover run: 3695 -> 3700 static Gaussians,
whole-image PSNR 22.31 -> 22.38 dB), and again when the tracker's depth levels (halved depths,
points and normals) became Warp kernels: their float32 arithmetic rounds differently from the
torch ops', which moved the trajectories by at most 0.04 mm with the masks unchanged (the
synthetic mover run: 3700 -> 3696 static Gaussians, ATE 0.1678 -> 0.1675 cm), and again when the
retrospective optimisation came to fit the background outside the moving regions to the static
map's render (``dynamic.preserve_background``): the synthetic mover run's trajectory and masks
unchanged, 1858 -> 1860 dynamic Gaussians, whole-image PSNR 22.38 -> 22.18 dB, moving 20.76 ->
20.50 dB; the TUM run's trajectory and masks unchanged, its PSNR over the pixels it masked 23.64
-> 23.14 dB; the static demo unchanged bit for bit (these runs take too few mapping steps to densify,
so the splitting added at the same time does not enter them), and once more when metrics.json
gained ``render_background_dynamic_alpha``, every other value unchanged bit for bit, and again
when the dynamic Gaussians' temporal bounds changed (birth times, a 0.15 s temporal scale, a
16-frame replay buffer): the trajectories, masks and static maps unchanged; the synthetic mover
run 1860 -> 2434 dynamic Gaussians, whole-image PSNR 22.18 -> 25.02 dB (SSIM 0.835 -> 0.901),
moving 20.50 -> 21.78 dB; the TUM run's scores changed in the fourth digit; the static demo
unchanged bit for bit; and once more when metrics.json gained ``map_non_finite_left_out`` and
``frames_without_ground_truth``, and once more when it gained ``rgb_without_depth`` (5 on the
TUM clip, 0 on the others), every other value unchanged bit for bit each time.
Every run must give the same trajectory (within 1e-6 m and 1e-6 in each quaternion component),
bit-identical masks, the same map sizes after every frame and the same metrics (timings and
memory aside).

The runs use one CPU thread (``OMP_NUM_THREADS=1``), as the recording did: the order of torch's
parallel reductions depends on the thread count, and the last bits of a sum would otherwise differ.

Re-recording (only ever from a commit whose behaviour is the reference):
``python tests/test_pipeline_regression.py RECORD_DIR`` writes the JSON from the code it imports.
"""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "tests" / "fixtures" / "pipeline_reference.json"
TUM_CLIP = REPO.parent / "shared" / "data" / "tum_fr1_xyz_37"
OPTIONS = ["--device", "cpu", "--set", "run.progress=false", "--set", "tracking.iterations=20", "--set",
           "mapping.iterations=20", "--set", "dynamic.iterations=10"]
"""Options of every reference run: fewer steps than the defaults, so the three runs fit the test suite."""
CASES = {
    "movers": ("configs/synthetic.yaml", []),
    "static_demo": ("configs/synthetic.yaml", []),
    "tum_scale_0.1": ("configs/tum.yaml", ["--scale", "0.1"]),
}
"""Case name -> (config, extra options)."""
UNTIMED = {"timings", "memory", "viewer"}
"""metrics.json keys that hold measurements of time and memory, not results."""


def generate(case: str, folder: Path) -> Path:
    """The input folder of ``case`` (the synthetic ones written into ``folder``)."""
    if case == "tum_scale_0.1":
        return TUM_CLIP
    from d2gslam_warp.data.synthetic import generate_synthetic

    if case == "movers":
        return generate_synthetic(folder, width=64, height=48, frames=30, seed=1, progress=False, movers=True)
    return generate_synthetic(folder, width=64, height=48, frames=60, seed=0, progress=False, movers=False)


def run_case(case: str, data: Path, out: Path) -> None:
    """``d2gslam run`` of ``case`` on one CPU thread (module docstring)."""
    config, extra = CASES[case]
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    command = [sys.executable, "-m", "d2gslam_warp.cli", "run", "--config", config, "--data", str(data), "--out",
               str(out), *OPTIONS, *extra]
    done = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]


def summarise(out: Path) -> dict:
    """What a run directory shows of the pipeline's results: poses, masks, map sizes, metrics."""
    rows = np.loadtxt(out / "trajectory.txt")
    masks = []
    for path in sorted((out / "masks").iterdir()):
        mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) > 0
        masks.append([path.name, int(mask.sum()), hashlib.sha1(np.packbits(mask).tobytes()).hexdigest()])
    metrics = json.loads((out / "metrics.json").read_text())
    sizes = [[s["frame"], s["gaussians"], s["dynamic_gaussians"]] for s in metrics["memory"]["timeline"]]
    results = {key: value for key, value in metrics.items() if key not in UNTIMED}
    results["dba"] = {key: value for key, value in results["dba"].items() if key != "final"}
    if "final" in metrics["dba"]:
        results["dba"]["final"] = {key: value for key, value in metrics["dba"]["final"].items() if key != "ms"}
    return {"positions": rows[:, 1:4].tolist(), "quaternions": rows[:, 4:8].tolist(), "masks": masks,
            "map_sizes": sizes, "metrics": results}


def assert_same_metrics(got, expected, path: str = "metrics") -> None:
    """Equal structure and values; floats to 1e-9 relative (the JSON round trip keeps them exact)."""
    if isinstance(expected, dict):
        assert sorted(got) == sorted(expected), f"{path}: keys differ"
        for key in expected:
            assert_same_metrics(got[key], expected[key], f"{path}.{key}")
    elif isinstance(expected, list):
        assert len(got) == len(expected), f"{path}: lengths differ"
        for i, (a, b) in enumerate(zip(got, expected)):
            assert_same_metrics(a, b, f"{path}[{i}]")
    elif isinstance(expected, float):
        assert got == pytest.approx(expected, rel=1e-9, abs=1e-12, nan_ok=True), f"{path}: {got} != {expected}"
    else:
        assert got == expected, f"{path}: {got!r} != {expected!r}"


@pytest.mark.parametrize("case", list(CASES))
def test_the_pipeline_reproduces_the_reference_runs(case, tmp_path):
    if case == "tum_scale_0.1" and not (TUM_CLIP / "rgb.txt").is_file():
        pytest.skip(f"real TUM clip not found at {TUM_CLIP} (../shared/data is absent)")
    expected = json.loads(REFERENCE.read_text())[case]
    run_case(case, generate(case, tmp_path / "data"), tmp_path / "out")
    got = summarise(tmp_path / "out")
    positions, reference = np.array(got["positions"]), np.array(expected["positions"])
    assert positions.shape == reference.shape
    assert np.abs(positions - reference).max() <= 1e-6, np.abs(positions - reference).max()
    assert np.abs(np.array(got["quaternions"]) - np.array(expected["quaternions"])).max() <= 1e-6
    assert got["masks"] == expected["masks"]
    assert got["map_sizes"] == expected["map_sizes"]
    assert_same_metrics(got["metrics"], expected["metrics"])


def record(folder: Path) -> None:
    """Run every case into ``folder`` and write the reference JSON (module docstring)."""
    reference = {}
    for case in CASES:
        if case == "tum_scale_0.1" and not (TUM_CLIP / "rgb.txt").is_file():
            raise SystemExit(f"{TUM_CLIP}: the TUM clip is needed to record")
        run_case(case, generate(case, folder / case / "data"), folder / case / "out")
        reference[case] = summarise(folder / case / "out")
        print(f"recorded {case}", flush=True)
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    REFERENCE.write_text(json.dumps(reference, indent=1) + "\n")


if __name__ == "__main__":
    record(Path(sys.argv[1]))
