"""torch layers against their numpy definitions and their documented behaviour."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from waterseg.geometry.lidar import gather as np_gather  # noqa: E402
from waterseg.geometry.lidar import scatter as np_scatter  # noqa: E402
from waterseg.geometry.lidar import scatter_index as np_scatter_index  # noqa: E402
from waterseg.models.fusion import CENFusion, UncertaintyFusion2D, UncertaintyFusion3D, create_image_fusion  # noqa: E402
from waterseg.models.pointnet2 import PointNet2Seg, farthest_point_sample, knn_group  # noqa: E402
from waterseg.models.projection import (  # noqa: E402
    dilate_index,
    gather_image_features,
    gather_map,
    scatter_features,
    scatter_index,
)


def _scene(seed=0, n=600, w=40, h=30):
    rng = np.random.default_rng(seed)
    pix = np.stack([rng.integers(-3, w + 3, n), rng.integers(-3, h + 3, n)], 1)
    valid = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h) & (rng.random(n) > 0.1)
    pix[~valid] = 0
    depth = rng.random(n) * 50 + 1
    return pix, valid, depth, (w, h)


@pytest.mark.parametrize("radius", [0, 1, 2])
def test_scatter_index_equals_numpy(radius):
    pix, valid, depth, size = _scene()
    ref = np_scatter_index(pix, valid, depth, size, dilation=radius)
    t = scatter_index(torch.tensor(pix)[None], torch.tensor(depth)[None], torch.tensor(valid)[None], size)
    t = dilate_index(t, torch.tensor(depth)[None], torch.tensor(valid)[None], radius)[0].numpy()
    np.testing.assert_array_equal(t, ref)


def test_scatter_features_equal_numpy_and_carry_gradients():
    pix, valid, depth, size = _scene(1)
    vals = np.random.default_rng(2).normal(size=(len(pix), 3)).astype(np.float32)
    ref = np_scatter(vals, pix, valid, depth, size, dilation=1)
    v = torch.tensor(vals, requires_grad=True)
    img, occ = scatter_features(
        v[None], torch.tensor(pix)[None], torch.tensor(depth)[None], torch.tensor(valid)[None], size, 1
    )
    np.testing.assert_allclose(img[0].permute(1, 2, 0).detach().numpy(), ref, rtol=0, atol=0)
    np.testing.assert_array_equal(occ[0, 0].numpy() > 0, np_scatter_index(pix, valid, depth, size, 1) >= 0)
    img.sum().backward()
    winners = np.unique(np_scatter_index(pix, valid, depth, size, 1))
    winners = winners[winners >= 0]
    has_grad = np.flatnonzero(np.abs(v.grad.numpy()).sum(1) > 0)
    np.testing.assert_array_equal(has_grad, winners)  # exactly the points that won a pixel get gradients


def test_gather_equals_numpy():
    pix, valid, _, (w, h) = _scene(3)
    feat = np.random.default_rng(4).normal(size=(h, w, 5)).astype(np.float32)
    ref = np_gather(feat, pix, valid)
    t = gather_image_features(
        torch.tensor(feat).permute(2, 0, 1)[None], torch.tensor(pix)[None], torch.tensor(valid)[None]
    )
    np.testing.assert_allclose(t[0].numpy(), ref)


def test_gather_map_empty_pixels_are_zero():
    idx = torch.tensor([[[0, -1], [1, 1]]])
    vals = torch.tensor([[[1.0], [2.0]]])
    out = gather_map(vals, idx)
    assert out.tolist() == [[[[1.0, 0.0], [2.0, 2.0]]]]


def test_farthest_point_sampling_and_knn_respect_validity():
    xyz = torch.tensor([[[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [5, 5, 0], [100, 100, 100]]])
    valid = torch.tensor([[True, True, True, True, False]])
    idx = farthest_point_sample(xyz, 3, valid)
    assert idx[0, 0] == 0 and set(idx[0].tolist()) == {0, 1, 2}  # distinct, never the invalid outlier
    nn_idx, d2 = knn_group(xyz[:, :1], xyz, 2, valid)
    assert nn_idx[0, 0].tolist() == [0, 3] and d2[0, 0, 0] == 0
    ball, _ = knn_group(xyz[:, :1], xyz, 3, valid, radius=8.0)
    assert ball[0, 0].tolist() == [0, 3, 0]  # beyond the radius: padded with the nearest


def test_pointnet_outputs_ignore_padding():
    torch.manual_seed(0)
    net = PointNet2Seg(2, levels=((32, 8, (8, 8, 16)), (8, 8, (16, 16, 32))), feature_dim=8).eval()
    xyz = torch.randn(1, 100, 3)
    feat = torch.randn(1, 100, 2)
    valid = torch.ones(1, 100, dtype=torch.bool)
    valid[0, 70:] = False
    with torch.no_grad():
        a = net(xyz, feat, valid)
        xyz2, feat2 = xyz.clone(), feat.clone()
        xyz2[0, 70:] = torch.randn(30, 3) * 50  # change only the padding
        feat2[0, 70:] = 7.0
        b = net(xyz2, feat2, valid)
    torch.testing.assert_close(a["logits"][0, :70], b["logits"][0, :70])
    assert (a["features"][0, 70:] == 0).all()


def test_cen_exchanges_exactly_the_channels_below_threshold():
    torch.manual_seed(0)
    cen = CENFusion(3, 4, 6, threshold=0.05).eval()
    with torch.no_grad():
        cen.bn[0].weight.copy_(torch.tensor([1.0, 0.01, 1.0, -0.02, 1.0, 1.0]))
        cen.bn[1].weight.copy_(torch.tensor([1.0, 1.0, 1.0, 1.0, 0.0, 0.3]))
    m2, m3 = cen.exchange_masks()
    assert m2.tolist() == [False, True, False, True, False, False]
    assert m3.tolist() == [False, False, False, False, True, False]
    x2, x3 = torch.randn(1, 3, 5, 5), torch.randn(1, 4, 5, 5)
    with torch.no_grad():
        y2 = cen.bn[0](cen.conv[0](x2))
        y3 = cen.bn[1](cen.conv[1](x3))
        out = cen(x2, x3)
    e2, e3 = y2.clone(), y3.clone()
    e2[:, [1, 3]] = y3[:, [1, 3]]
    e3[:, [4]] = y2[:, [4]]
    torch.testing.assert_close(out, torch.relu(e2) + torch.relu(e3))
    # the L1 penalty covers the first half of the image's gammas and the second half of LiDAR's
    expected = (cen.bn[0].weight[:3].abs().sum() + cen.bn[1].weight[3:].abs().sum()).item()
    assert cen.l1_penalty().item() == pytest.approx(expected)


@pytest.mark.parametrize("name", ["max", "sum", "concat", "cbam", "cen"])
def test_image_fusions_shape(name):
    f = create_image_fusion(name, 8, 5, 12)
    assert f(torch.randn(2, 8, 9, 11), torch.randn(2, 5, 9, 11)).shape == (2, 12, 9, 11)


def test_prediction_fusion_rules():
    o2d, o3d = torch.randn(1, 2, 4, 4), torch.randn(1, 2, 4, 4)
    occ = torch.zeros(1, 1, 4, 4)
    occ[..., :2] = 1
    for rule, fn in (("max", torch.maximum), ("sum", torch.add), ("mean", lambda a, b: (a + b) / 2)):
        out = UncertaintyFusion2D(rule=rule)(o2d, o3d, occ)
        torch.testing.assert_close(out[..., :2], fn(o2d, o3d)[..., :2])
        torch.testing.assert_close(out[..., 2:], o2d[..., 2:])  # no LiDAR there: the image decides
    u = UncertaintyFusion2D().eval()
    out = u(o2d, o3d, torch.zeros_like(occ))
    torch.testing.assert_close(out, o2d)  # without points the refined 2D is the 2D prediction
    p2, p3 = torch.randn(2, 7, 2), torch.randn(2, 7, 2)
    f3 = UncertaintyFusion3D().eval()
    w = f3(p2, p3)
    assert w.shape == (2, 7, 2)
    torch.testing.assert_close(UncertaintyFusion3D(rule="mean")(p2, p3), (p2 + p3) / 2)


def test_encoder_weights_from_a_local_file(tmp_path):
    from waterseg import ConfigError, DataError
    from waterseg.models.nets2d import create_net2d

    torch.manual_seed(1)
    donor = create_net2d("deeplabv3plus", 3)
    path = tmp_path / "encoder.pt"
    torch.save(donor.inner.encoder.state_dict(), path)
    torch.manual_seed(2)
    net = create_net2d("deeplabv3plus", 3, encoder_weights=str(path))
    for k, v in donor.inner.encoder.state_dict().items():
        assert torch.equal(net.inner.encoder.state_dict()[k], v), k
    fcn = create_net2d("fcn", 3, encoder_weights=str(path))  # the same resnet18 encoder fits the FCN
    assert torch.equal(fcn.inner.encoder.conv1.weight, donor.inner.encoder.conv1.weight)
    with pytest.raises(DataError, match="not found"):
        create_net2d("fcn", 3, encoder_weights=str(tmp_path / "nope.pt"))
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(DataError, match="junk.pt"):
        create_net2d("fcn", 3, encoder_weights=str(tmp_path / "junk.pt"))
    with pytest.raises(ConfigError, match="no pretrained encoder"):
        create_net2d("unet", 3, encoder_weights=str(path))
    with pytest.raises(ConfigError):
        create_net2d("segformer", 3)
