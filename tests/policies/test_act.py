"""ACT: ResNet-18 in torchvision's names, the CVAE (z = 0 at test), chunked keyposes, learning a batch."""

from __future__ import annotations

import pytest
import torch

from biroad.nn import WeightsError, save_weights
from biroad.policies import make_policy
from biroad.policies.act.modeling import ResNet
from tests.helpers import INSTRUCTIONS, fitted, synthetic_batch


def test_the_paper_backbone_is_resnet18_without_its_classifier():
    net = ResNet((64, 128, 256, 512), (2, 2, 2, 2), "batch", maxpool=True)
    sd = net.state_dict()
    weights = sum(
        v.numel() for k, v in sd.items() if not k.endswith(("running_mean", "running_var", "batches_tracked"))
    )
    assert weights == 11_689_512 - 513_000  # torchvision's resnet18, less fc (512 x 1000 + 1000)
    assert "layer2.0.downsample.1.running_var" in sd and "fc.weight" not in sd
    assert net(torch.zeros(1, 3, 128, 128)).shape == (1, 512, 4, 4)


def test_the_pretrained_backbone_loads_strictly(tmp_path):
    policy = make_policy("act", "debug", instructions=INSTRUCTIONS)
    donor = ResNet(policy.config.backbone_widths, policy.config.backbone_blocks, "group", maxpool=True)
    torch.nn.init.normal_(donor.conv1.weight)
    save_weights(donor, tmp_path / "resnet.safetensors")
    policy = make_policy(
        "act", "debug", instructions=INSTRUCTIONS, backbone_weights=str(tmp_path / "resnet.safetensors")
    )
    policy.load_pretrained()
    assert torch.equal(policy.backbone.conv1.weight, donor.conv1.weight)
    other = make_policy(
        "act", "debug", backbone_widths=(8, 8, 8, 16), backbone_weights=str(tmp_path / "resnet.safetensors")
    )
    with pytest.raises(WeightsError):
        other.load_pretrained()


def test_the_prediction_takes_z_zero_and_the_loss_adds_the_kl_term():
    torch.manual_seed(0)
    policy = fitted(make_policy("act", "debug", instructions=INSTRUCTIONS)).eval()
    batch = synthetic_batch(policy, b=3)
    a = policy.predict(batch, generator=torch.Generator().manual_seed(1))
    b = policy.predict(batch, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b)  # no sampling at test
    loss, info = policy.compute_loss({**batch, "generator": torch.Generator().manual_seed(0)})
    assert info["loss/kl"] >= 0
    torch.testing.assert_close(loss.item(), info["loss/l1"] + policy.config.kl_weight * info["loss/kl"])
    no_vae = fitted(make_policy("act", "debug", instructions=INSTRUCTIONS, use_vae=False)).eval()
    assert no_vae.compute_loss(batch)[1]["loss/kl"] == 0.0
    assert not any(n.startswith("vae") for n, _ in no_vae.named_parameters())


@pytest.mark.slow
def test_act_learns_a_batch_of_chunks():
    torch.manual_seed(0)
    policy = fitted(make_policy("act", "debug", instructions=INSTRUCTIONS, dropout=0.0)).train()
    batch = {**synthetic_batch(policy, b=4), "generator": None}
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        loss, info = policy.compute_loss(batch)
        first = first if first is not None else info["loss/l1"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert info["loss/l1"] < 0.3 * first, (first, info["loss/l1"])


def test_fine_tokens_double_the_token_grid_and_keep_each_token_at_its_cell():
    torch.manual_seed(0)
    coarse = fitted(make_policy("act", "debug", instructions=INSTRUCTIONS, token_xyz=True)).eval()
    fine = fitted(make_policy("act", "debug", instructions=INSTRUCTIONS, token_xyz=True, fine_tokens=True)).eval()
    assert fine.config.stride == coarse.config.stride // 2 == fine.config.backbone_stride // 2
    batch = synthetic_batch(fine, b=2)
    ncam, side = len(fine.config.cameras), fine.config.image_size // coarse.config.stride
    tokens, pos = coarse.observation_tokens(batch)
    assert tokens.shape[1] == pos.shape[1] == 2 + ncam * side**2
    tokens, pos = fine.observation_tokens(batch)
    assert tokens.shape[1] == pos.shape[1] == 2 + ncam * (2 * side) ** 2
    assert fine.predict(batch).shape == coarse.predict(batch).shape
    # the backbone's parameters are the same; only the third stage's projection is added
    extra = {n for n, _ in fine.named_parameters()} - {n for n, _ in coarse.named_parameters()}
    assert extra == {"fine_proj.weight", "fine_proj.bias"}
    with pytest.raises(ValueError, match="multiple of"):
        make_policy("act", "debug", image_size=100)
