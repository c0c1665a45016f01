"""Frozen ViT features: the hooked block's tokens, local loading, one-line weight errors, once per frame."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import softac  # noqa: F401
from softac.nets.vit import FeatureHead, FrozenViT, ViTFeatures, ViTWeightsError, load_backbone


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    return FrozenViT.build(None, "tiny", block=0, pool=2, quiet=True)


def test_tokens_are_the_hooked_blocks_cls_and_pooled_patches(tiny):
    frames = torch.randint(0, 256, (3, 64, 64), dtype=torch.uint8)
    tokens = tiny(frames)
    assert tokens.shape == (3, 5, 32)
    with torch.no_grad():
        hidden = tiny.backbone(pixel_values=tiny.pixels(frames), interpolate_pos_encoding=True,
                               output_hidden_states=True).hidden_states[1]  # output of block 0
    standardised = lambda t: torch.nn.functional.layer_norm(t, (32,), eps=1e-5)  # each token over its features
    assert torch.allclose(tokens[:, 0], standardised(hidden[:, 0]), atol=1e-5)
    patches = hidden[:, 1:].reshape(3, 4, 4, 32)  # 64 / 16 = 4 x 4 patches
    top_left = patches[:, :2, :2].mean((1, 2))
    assert torch.allclose(tokens[:, 1], standardised(top_left), atol=1e-5)
    assert not any(p.requires_grad for p in tiny.parameters())
    assert tiny.attention(frames).shape == (3, 4, 4)


def test_random_init_backbone_is_the_same_everywhere_and_leaves_the_rng_alone():
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a = FrozenViT.build(None, "tiny", quiet=True)
    assert torch.equal(torch.get_rng_state(), before)
    torch.rand(7)
    b = FrozenViT.build(None, "tiny", quiet=True)
    frames = torch.randint(0, 256, (2, 64, 64), dtype=torch.uint8)
    assert torch.equal(a(frames), b(frames))


def test_loads_from_a_local_directory_and_reports_missing_or_mismatched_weights(tiny, tmp_path):
    model_dir = tmp_path / "dino"
    tiny.backbone.save_pretrained(model_dir)
    loaded = FrozenViT.build(str(model_dir), block=0, pool=2)
    frames = torch.randint(0, 256, (2, 64, 64), dtype=torch.uint8)
    assert loaded.pretrained and torch.allclose(loaded(frames), tiny(frames), atol=1e-6)

    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ViTWeightsError, match=r"no ViT weights in .*config\.json and model\.safetensors"):
        load_backbone(str(empty))
    with pytest.raises(ViTWeightsError, match="no ViT weights at .*softac pretrain dino arch=dino-vits16"):
        load_backbone(str(tmp_path / "nowhere"))
    cfg = json.loads((model_dir / "config.json").read_text())
    cfg["hidden_size"] = 48
    cfg["intermediate_size"] = 96
    (model_dir / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ViTWeightsError) as e:
        load_backbone(str(model_dir))
    assert "\n" not in str(e.value) and "facebook/dino-vits16" in str(e.value)
    with pytest.raises(ViTWeightsError, match="unknown backbone"):
        load_backbone(None, "vit-huge")


def test_loads_from_a_weights_file_and_refuses_another_backbones_in_one_line(tiny, tmp_path):
    from safetensors.torch import save_file

    weights = tmp_path / "tiny.safetensors"
    save_file({f"vit.{k}": v.contiguous() for k, v in tiny.backbone.state_dict().items()}, str(weights))
    loaded = FrozenViT.build(str(weights), "tiny", block=0, pool=2)
    frames = torch.randint(0, 256, (2, 64, 64), dtype=torch.uint8)
    assert loaded.pretrained and torch.allclose(loaded(frames), tiny(frames), atol=1e-6)
    torch.save(tiny.backbone.state_dict(), tmp_path / "tiny.pt")
    assert FrozenViT.build(str(tmp_path / "tiny.pt"), "tiny", block=0, pool=2).pretrained
    # The tiny ViT's tensors given as ViT-S/16 weights: every shape differs.
    with pytest.raises(ViTWeightsError) as e:
        load_backbone(str(weights), "dino-vits16")
    assert "\n" not in str(e.value) and "does not hold dino-vits16 weights" in str(e.value)
    (tmp_path / "broken.safetensors").write_bytes(b"not a weights file")
    with pytest.raises(ViTWeightsError, match="is not a readable weights file"):
        load_backbone(str(tmp_path / "broken.safetensors"), "tiny")


def test_bf16_backbone_gives_the_fp32_tokens_within_rounding():
    """vit_dtype bf16 (auto where the CPU has native bf16): the same weights in bf16, fp32 tokens out."""
    fp32 = FrozenViT.build(None, "tiny", block=-1, pool=2, quiet=True)
    bf16 = FrozenViT.build(None, "tiny", block=-1, pool=2, quiet=True, dtype=torch.bfloat16)
    assert all(p.dtype == torch.bfloat16 for p in bf16.backbone.parameters())
    frames = torch.randint(0, 256, (3, 64, 64), dtype=torch.uint8)
    a, b = fp32(frames), bf16(frames)
    assert b.dtype == torch.float32 and not torch.equal(a, b)
    assert torch.nn.functional.cosine_similarity(a.flatten(1), b.flatten(1)).min() > 0.999
    env = gym.make("softac/Racing-v0", size=64, features="vit", vit_arch="tiny", vit_dtype="bf16")
    assert env.get_wrapper_attr("vit").dtype == torch.bfloat16
    with pytest.raises(ValueError, match="vit_dtype must be one of bf16, fp32, auto, got 'fp16'"):
        gym.make("softac/Racing-v0", size=64, features="vit", vit_arch="tiny", vit_dtype="fp16")
    for bad, match in (({"vit_pool": 0}, "vit_pool: .* must be an integer >= 1, got 0"),
                       ({"vit_pool": 5}, "vit_pool: 5 is more than the 4 patches a side of 64-pixel frames"),
                       ({"vit_size": 8}, "vit_size: .* >= the patch size 16, got 8")):
        with pytest.raises(ValueError, match=match):
            gym.make("softac/Racing-v0", size=64, features="vit", vit_arch="tiny", **bad)


def test_env_features_leaf_encodes_each_frame_once(tiny):
    env = gym.make("softac/Racing-v0", size=64)
    calls = []
    tiny.backbone.register_forward_hook(lambda *a: calls.append(1))
    env = ViTFeatures(env, tiny)
    obs, _ = env.reset(seed=0)
    assert obs["features"].shape == (4, 5, 32) and obs["features"].dtype == np.float16
    assert len(calls) == 1
    for _ in range(5):
        prev = obs
        obs, *_ = env.step(np.array([0.0, 0.5, 0.0], np.float32))
        assert np.array_equal(obs["features"][:-1], prev["features"][1:])
    assert len(calls) == 6  # one backbone call per frame collected
    newest = tiny(torch.as_tensor(obs["image"][-1])[None])[0].numpy().astype(np.float16)
    assert np.array_equal(obs["features"][-1], newest)
    assert env.get_wrapper_attr("frame_stacks") == ("image", "features")


def test_dino_asymmetric_agent_reads_stored_features_through_a_trainable_head():
    from softac.algos.sac import SACLearner
    from softac.config import SACConfig

    env = gym.make("softac/Racing-v0", features="vit", vit_arch="tiny", vit_block=-1)
    space = env.observation_space
    algo = SACLearner(SACConfig(actor_keys=("features",), critic_keys=("features", "state"), hidden_sizes=(16,),
                                encoder_features=8, precision="fp32"), space, 3)
    head = algo.critic.encoder.leaf["features"]
    assert isinstance(head, FeatureHead) and algo.actor.encoder.leaf["features"].module is head
    obs, _ = env.reset(seed=0)
    a = algo.act({"features": torch.as_tensor(obs["features"])[None]}, deterministic=True)
    assert a.shape == (1, 3) and torch.all(a.abs() <= 1)


def test_head_over_standardised_tokens_is_layernorm_then_linear_on_the_raw_ones():
    """The env stores tokens standardised once per frame; the head folds its LayerNorm's affine part into the
    projection. Same outputs and same gradients as LayerNorm + Linear on the raw tokens, same parameters."""
    from torch.nn import functional as F

    from softac.nets.vit import TOKEN_EPS

    torch.manual_seed(0)
    head = FeatureHead(4, 5, 32, out_dim=8, token_dim=6)
    with torch.no_grad():  # a trained LayerNorm is not the identity
        head.tokens[0].weight.uniform_(0.5, 1.5)
        head.tokens[0].bias.normal_()
    reference = lambda raw: head.project(head.tokens(raw).flatten(1))
    raw = torch.randn(3, 4, 5, 32) * 7 + 2
    standardised = F.layer_norm(raw, (32,), eps=TOKEN_EPS)
    a, b = head(standardised), reference(raw)
    assert torch.allclose(a, b, atol=1e-5)
    ga = torch.autograd.grad(a.square().sum(), list(head.parameters()))
    gb = torch.autograd.grad(b.square().sum(), list(head.parameters()))
    assert all(torch.allclose(x, y, atol=1e-4) for x, y in zip(ga, gb))
