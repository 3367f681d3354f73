import numpy as np
import pytest
import torch

from monoavoid.perception.collection import CollectConfig, DepthDataset, collect_depth, load_depth_dataset
from monoavoid.perception.estimator import DepthEstimator
from monoavoid.perception.metrics import depth_metrics
from monoavoid.perception.network import DepthNet, denormalise_depth, normalise_depth
from monoavoid.perception.training import TrainDepthConfig, history_indices, train_depth
from monoavoid.weights_io import WeightsError


def test_table1_network_shapes_and_size():
    net = DepthNet()
    assert net(torch.zeros(2, 3, 144, 256)).shape == (2, 1, 9, 16)
    assert 750_000 < sum(p.numel() for p in net.parameters()) < 760_000  # 755k, as measured for Table 1
    assert DepthNet(frames_in=3)(torch.zeros(1, 9, 144, 256)).shape == (1, 1, 9, 16)
    kernels = [m.kernel_size[0] for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    strides = [m.stride[0] for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert kernels == [5, 5, 3, 3, 3, 3, 3] and strides == [2, 2, 2, 2, 1, 1, 1]


def test_depth_normalisation_round_trip():
    depth = torch.tensor([0.0, 7.5, 15.0, 30.0, 45.0])
    assert torch.allclose(normalise_depth(depth), torch.tensor([-1.0, -0.5, 0.0, 1.0, 1.0]))
    assert torch.allclose(denormalise_depth(normalise_depth(depth[:4])), depth[:4])


def test_metrics_on_hand_worked_values():
    truth = np.full((2, 9, 16), 15.0)  # normalised 0
    perfect = depth_metrics(truth, truth.copy())
    assert perfect["mae"] == 0 and perfect["huber"] == 0 and perfect["delta_1.25"] == 1.0
    off = depth_metrics(truth, truth + 3.0)  # normalised error 0.2 everywhere
    assert off["mae"] == pytest.approx(0.2) and off["mse"] == pytest.approx(0.04)
    assert off["huber"] == pytest.approx(0.02)  # 0.5 * 0.2^2
    assert off["rmsle"] == pytest.approx(abs(np.log(2.0) - np.log(1.8)))
    assert off["mae_m"] == pytest.approx(3.0) and off["abs_rel"] == pytest.approx(0.2)
    assert off["cells_near"] == 0
    near = depth_metrics(np.full((1, 9, 16), 5.0), np.full((1, 9, 16), 8.0))
    assert near["mae_m_near"] == pytest.approx(3.0) and near["delta_1.25_near"] == 0.0


def test_history_indices_stay_inside_a_clip():
    data = DepthDataset(images=np.zeros((6, 1, 1, 3), np.uint8), depth=np.zeros((6, 9, 16), np.float32),
                        steps=np.array([4, 5, 6, 20, 21, 3]), course_seed=np.array([1, 1, 1, 1, 1, 2]),
                        is_val=np.zeros(6, bool))
    assert history_indices(data, 3).tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 2], [3, 3, 3], [3, 3, 4], [5, 5, 5]]


@pytest.mark.slow
def test_collection_resumes_to_the_same_data(tmp_path):
    whole = tmp_path / "whole"
    parts = tmp_path / "parts"
    collect_depth(CollectConfig(frames=240, seed=40, out_dir=str(whole), shard_courses=1))

    def killed_after_one_course(done, total):
        raise KeyboardInterrupt  # at the first progress report, as if the run were killed here

    with pytest.raises(KeyboardInterrupt):
        collect_depth(CollectConfig(frames=240, seed=40, out_dir=str(parts), shard_courses=1), killed_after_one_course)
    (parts / "shard_99999.npz.tmp").write_bytes(b"half-written shard of a killed run")
    assert 0 < load_depth_dataset(parts).images.shape[0] < 240
    collect_depth(CollectConfig(frames=240, seed=40, out_dir=str(parts), shard_courses=1))
    a, b = load_depth_dataset(whole), load_depth_dataset(parts)
    assert len(a) == len(b) == 240
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.course_seed, b.course_seed)
    assert np.array_equal(a.images, b.images)
    with pytest.raises(ValueError, match="seed=40, not 41"):
        collect_depth(CollectConfig(frames=130, seed=41, out_dir=str(parts)))


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["local", "ray"])
def test_collection_on_workers_writes_what_one_process_writes(tmp_path, backend):
    import json

    from monoavoid.system.collect_depth import collect_depth_parallel

    if backend == "ray":
        pytest.importorskip("ray")
    config = CollectConfig(frames=300, seed=40, out_dir=str(tmp_path / "one"), shard_courses=2)
    collect_depth(config)
    parallel = CollectConfig(**{**config.__dict__, "out_dir": str(tmp_path / "two")})
    collect_depth_parallel(parallel, workers=2, backend=backend)
    a, b = load_depth_dataset(tmp_path / "one"), load_depth_dataset(tmp_path / "two")
    assert len(a) == len(b) == 300
    assert np.array_equal(a.images, b.images) and np.array_equal(a.course_seed, b.course_seed)
    shards = [json.loads((tmp_path / d / "manifest.json").read_text())["shards"] for d in ("one", "two")]
    assert shards[0] == shards[1]  # the same files, course for course


def test_missing_data_folder_names_the_command(tmp_path):
    with pytest.raises(FileNotFoundError, match="monoavoid collect-depth"):
        load_depth_dataset(tmp_path)


@pytest.mark.slow
def test_training_resumes_and_saved_weights_reload_identically(tmp_path):
    data = tmp_path / "data"
    collect_depth(CollectConfig(frames=60, seed=70, out_dir=str(data), val_every=2, shard_courses=1))
    config = TrainDepthConfig(data_dir=str(data), out_dir=str(tmp_path / "run"), epochs=1, batch_size=8, threads=1)
    first = train_depth(config)
    assert first["epochs_run"] == 1 and first["val_courses"] >= 1
    resumed = train_depth(TrainDepthConfig(**{**config.__dict__, "epochs": 2}))
    assert resumed["epochs_run"] == 2 and len(resumed["history"]) == 2
    estimator = DepthEstimator(tmp_path / "run" / "best.safetensors", precision="fp32")
    images = load_depth_dataset(data).images[:4]
    out = estimator(images)
    assert out.shape == (4, 9, 16) and np.array_equal(out, estimator(images))
    with pytest.raises(ValueError, match="frames_in"):
        train_depth(TrainDepthConfig(**{**config.__dict__, "frames_in": 2}))


def test_missing_or_corrupt_weights_name_the_file_and_the_command(tmp_path):
    with pytest.raises(WeightsError, match=r"nothing.safetensors is missing; make it with `monoavoid collect-depth"):
        DepthEstimator(tmp_path / "nothing.safetensors")
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"not a safetensors file at all")
    with pytest.raises(WeightsError, match=r"corrupt.safetensors is corrupt"):
        DepthEstimator(corrupt)


def test_bf16_and_fp32_inference_agree(env):
    obs, _ = env.reset(seed=123)
    images = np.stack([obs["image"]] * 2)
    bf16 = DepthEstimator(precision="bf16").normalised(images)
    fp32 = DepthEstimator(precision="fp32").normalised(images)
    assert float((bf16 - fp32).abs().max()) < 0.05  # normalised units (0.75 m)
    assert float(fp32.std()) > 0.1  # a real depth map, not a constant


@pytest.mark.parametrize(("capabilities", "expected"), [
    ({"architecture": "x86_64", "avx512_bf16": False, "amx_bf16": False}, False),  # AVX-512 only: oneDNN emulates
    ({"architecture": "x86_64", "avx512_bf16": True, "amx_bf16": False}, True),
    ({"architecture": "x86_64", "avx512_bf16": False, "amx_bf16": True}, True),
    ({"architecture": "aarch64"}, True),
])
def test_bf16_is_used_only_where_the_cpu_has_it_natively(monkeypatch, capabilities, expected):
    """oneDNN says bf16 is supported on any AVX-512 CPU, but without AVX512-BF16 or AMX it is emulated and ~3x
    slower than fp32 (18.1 against 6.0 ms an image, measured): auto precision must then pick fp32."""
    import torch

    from monoavoid.perception import estimator

    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True, raising=False)
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: capabilities, raising=False)
    assert estimator.bf16_supported() is expected
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False, raising=False)
    assert estimator.bf16_supported() is False  # oneDNN without bf16 at all: never


def test_an_older_torch_that_cannot_name_the_cpus_instruction_sets_gets_fp32_on_x86(monkeypatch):
    import platform

    import torch

    from monoavoid.perception import estimator

    assert hasattr(torch.cpu, "get_capabilities")  # the torch this project pins can name them
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True, raising=False)
    monkeypatch.delattr(torch.cpu, "get_capabilities")
    monkeypatch.setattr(platform, "machine", lambda: "x86_64")
    assert estimator.bf16_supported() is False
    monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    assert estimator.bf16_supported() is True
