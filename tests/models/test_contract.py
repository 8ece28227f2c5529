"""One contract for every model: forward / backward, output shapes for several input sizes, save / load
round trip, eval-mode determinism. Each architecture is a three-line subclass."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from tests.models.conftest import tiny_batch, tiny_config  # noqa: E402
from waterseg.models import CMNet  # noqa: E402
from waterseg.train import load_model, save_model  # noqa: E402

pytestmark = pytest.mark.slow


class ModelContract:
    net2d = "unet"
    point_branch = True
    extra: tuple[tuple[str, object], ...] = ()  # extra model config fields
    sizes = ((48, 64), (37, 50))

    def make(self) -> CMNet:
        torch.manual_seed(0)
        return CMNet(tiny_config(net2d=self.net2d, point_branch=self.point_branch, **dict(self.extra)))

    def test_forward_backward(self):
        model = self.make().train()
        batch = tiny_batch()
        out = model(batch)
        keys = {"logits_2d", "logits_2d_refined"} | (
            {"logits_3d", "logits_3d_refined"} if self.point_branch else set()
        )
        assert set(out) == keys
        loss = sum(v.float().mean() for v in out.values())
        loss.backward()
        grads = [p.grad for p in model.parameters() if p.requires_grad]
        assert sum(g is not None and bool(torch.isfinite(g).all()) for g in grads) >= 0.9 * len(grads)

    @pytest.mark.parametrize("size_index", [0, 1])
    def test_output_shapes(self, size_index):
        h, w = self.sizes[size_index]
        model = self.make().eval()
        batch = tiny_batch(b=1, n=128, h=h, w=w)
        with torch.no_grad():
            out = model(batch)
        assert out["logits_2d"].shape == (1, 2, h, w) and out["logits_2d_refined"].shape == (1, 2, h, w)
        if self.point_branch:
            assert out["logits_3d"].shape == (1, 128, 2) and out["logits_3d_refined"].shape == (1, 128, 2)

    def test_save_load_roundtrip_and_determinism(self, tmp_path):
        model = self.make()
        model.train()
        model(tiny_batch())  # move the BatchNorm statistics away from their initial values
        model.eval()
        batch = tiny_batch(b=1, seed=3)
        with torch.no_grad():
            a = model(batch)
            b = model(batch)
        for k in a:
            assert torch.equal(a[k], b[k])  # eval mode is deterministic
        path = tmp_path / "m.pt"
        save_model(model, path)
        loaded, _ = load_model(path)
        assert loaded.config == model.config
        with torch.no_grad():
            c = loaded(batch)
        for k in a:
            torch.testing.assert_close(a[k], c[k])


class TestCMUNet(ModelContract):
    pass


class TestCMUNetWithImageContext(ModelContract):
    extra = (("image_context", 2), ("image_stride", 2))


class TestCMFCN(ModelContract):
    net2d = "fcn"


class TestCMDeepLabV3Plus(ModelContract):
    net2d = "deeplabv3plus"


class TestUNetImageOnly(ModelContract):
    point_branch = False


class TestDeepLabV3PlusImageOnly(ModelContract):
    net2d = "deeplabv3plus"
    point_branch = False


class TestFCNImageOnly(ModelContract):
    net2d = "fcn"
    point_branch = False
