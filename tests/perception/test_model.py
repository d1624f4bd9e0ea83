import numpy as np
import pytest
import torch
from torch import nn

from racing.perception.common.encoder import count_parameters
from racing.perception.sonarnet.model import SonarNet, SonarNetConfig


def test_shape_range_and_size():
    torch.manual_seed(0)
    model = SonarNet().eval()
    assert 500_000 <= count_parameters(model) <= 2_000_000
    frames = torch.randint(0, 256, (5, 3, 64, 64), dtype=torch.uint8)
    with torch.no_grad():
        rays = model(frames)
    assert rays.shape == (5, 19)
    assert float(rays.min()) > 0.0 and float(rays.max()) < 1.0
    # batched inference equals one frame at a time
    with torch.no_grad():
        single = torch.cat([model(frames[k:k + 1]) for k in range(5)])
    np.testing.assert_allclose(rays.numpy(), single.numpy(), atol=1e-5)


def test_unpooling_reuses_the_encoders_indices():
    model = SonarNet(SonarNetConfig()).eval()
    seen = []
    model.unpool.register_forward_hook(lambda module, args, out: seen.append((args[1].shape, out.shape)))
    with torch.no_grad():
        model(torch.zeros(1, 3, 64, 64))
    assert [tuple(out[-2:]) for _, out in seen] == [(8, 8), (16, 16)]


def test_leaky_relu_everywhere():
    model = SonarNet()
    activations = {type(m).__name__ for m in model.modules() if "ReLU" in type(m).__name__}
    assert activations == {"LeakyReLU"}


@pytest.mark.slow
@pytest.mark.parametrize("architecture", ["sonarnet", "segnet"])
def test_batch_norm_folds_into_the_convolutions_without_changing_the_outputs(architecture):
    from racing.perception.common.encoder import fused_for_inference
    from racing.perception.segmentation.model import SegNet

    torch.manual_seed(0)
    model = SonarNet() if architecture == "sonarnet" else SegNet()
    frames = torch.randint(0, 256, (8, 3, 64, 64), dtype=torch.uint8)
    model.train()
    for _ in range(3):  # running statistics away from their initial 0 and 1
        model(frames)
    for norm in (m for m in model.modules() if isinstance(m, nn.BatchNorm2d)):
        nn.init.uniform_(norm.weight, 0.5, 1.5)
        nn.init.uniform_(norm.bias, -0.2, 0.2)
    model.eval()
    fused = fused_for_inference(model)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fused.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.modules())  # the model itself is left as it was
    with torch.no_grad():
        before, after = model(frames), fused(frames)
    if architecture == "segnet":
        before, after = before.logits, after.logits
    torch.testing.assert_close(after, before, rtol=1e-3, atol=1e-3)  # float rounding; a wrong fold is off by O(0.1)


def test_the_common_core_imports_no_model_above_it():
    """common/ reads every architecture's checkpoints, and imports the model's module only when it reads one."""
    import subprocess
    import sys

    code = ("import sys; import racing.perception.common.checkpoint, racing.perception.common.collect, "
            "racing.perception.common.dataset, racing.perception.common.encoder, racing.perception.common.training, "
            "racing.perception.common.weighting; "
            "print(sorted(m for m in sys.modules if m.startswith('racing.perception.') "
            "and not m.startswith('racing.perception.common')))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert run.stdout.strip() == "[]"
