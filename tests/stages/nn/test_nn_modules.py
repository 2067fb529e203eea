"""Parameter counts and shapes of the networks in stages/nn."""
from __future__ import annotations

import pytest
import torch

from stages.nn.align_head import AlignHead
from stages.nn.camera_encoder import CameraEncoder
from stages.nn.projector import Projector
from stages.nn.radar_encoder import PositionEmbedding, RadarEncoder
from stages.nn.resnet import count_parameters, resnet18

torch.set_num_threads(1)

# torchvision's resnet18 has 11,689,512 parameters; without its fc (512·1000 + 1000) 11,176,512.
TRUNK_3CH = 11_176_512
CONV1_PER_CHANNEL = 64 * 7 * 7
PETR_MLP = (2 * 128 + 128) + (128 * 128 + 128)
XATTN_POOL = 32 * 512 + 2 * 512 + (3 * 512 * 512 + 3 * 512) + (512 * 512 + 512)


def test_resnet18_trunk_matches_torchvision_count():
    assert count_parameters(resnet18(3)) == TRUNK_3CH
    assert count_parameters(resnet18(66)) == TRUNK_3CH + 63 * CONV1_PER_CHANNEL


@pytest.mark.parametrize("channels", [5, 66])
def test_radar_encoder_parameter_counts(channels):
    trunk = TRUNK_3CH + (channels - 3) * CONV1_PER_CHANNEL
    assert count_parameters(RadarEncoder(channels, "avg")) == trunk + PETR_MLP
    assert count_parameters(RadarEncoder(channels, "xattn")) == trunk + PETR_MLP + XATTN_POOL
    assert count_parameters(RadarEncoder(5, "avg")) == 11_199_680


def test_projector_count_at_qwen_3b_width():
    assert count_parameters(Projector(512, 2048, "layernorm")) == 5_251_072
    assert count_parameters(Projector(512, 2048, "none")) == 5_251_072 - 2 * 2048


def test_camera_encoder_and_head_counts():
    assert count_parameters(CameraEncoder("avg")) == TRUNK_3CH
    assert count_parameters(AlignHead(2048, 768)) == 2048 * 768 + 768


@pytest.mark.parametrize("channels", [5, 66])
@pytest.mark.parametrize("pool,tokens", [("avg", 16), ("xattn", 32)])
@pytest.mark.parametrize("geometry", [(64, 27), (128, 53)])
def test_radar_encoder_token_shapes(channels, pool, tokens, geometry):
    enc = RadarEncoder(channels, pool=pool).eval()
    with torch.no_grad():
        out = enc(torch.randn(2, channels, *geometry))
    assert out.shape == (2, tokens, 512)
    assert torch.isfinite(out).all()


def test_full_geometry_feature_maps_match_the_paper():
    # Paper §III-B: layer2 is 128 × 32 × 14 and layer4 512 × 8 × 4 for a 256 × 107 input.
    enc = RadarEncoder(5).eval()
    b = enc.backbone
    with torch.no_grad():
        x = torch.randn(1, 5, 256, 107)
        l2 = b.layer2(b.layer1(b.stem(x)))
        assert l2.shape == (1, 128, 32, 14)
        assert enc.feature_map(x).shape == (1, 512, 8, 4)
        assert enc(x).shape == (1, 16, 512)


@pytest.mark.parametrize("stride,grid", [(32, (2, 1)), (16, (4, 2)), (8, (8, 4))])
def test_output_stride_dilates_instead_of_striding(stride, grid):
    # The demo geometry (64 × 27) is 4× smaller per axis than the full one; output stride 8
    # gives it the paper's 8 × 4 layer4 grid with the same weights (decision 0069).
    enc = RadarEncoder(5, output_stride=stride).eval()
    assert count_parameters(enc) == 11_199_680
    x = torch.randn(1, 5, 64, 27)
    with torch.no_grad():
        fmap = enc.feature_map(x)
        assert fmap.shape == (1, 512, *grid)
        tokens = enc(x)
    # 16 tokens from 2 cells repeat; from 8 × 4 cells every token is its own average.
    assert len(torch.unique(tokens.round(decimals=5), dim=1)[0]) == min(16, grid[0] * grid[1])
    with pytest.raises(ValueError, match="output_stride"):
        resnet18(5, output_stride=4)


@pytest.mark.parametrize("geometry,stride,cells", [("full", 32, (8, 4)), ("demo", 8, (8, 4)),
                                                   ("test", 8, (4, 2))])
def test_auto_stride_gives_distinct_cells_at_every_geometry(geometry, stride, cells):
    # Issue 12: the radar tokens must resolve the scene across range and azimuth. `auto` keeps
    # the paper's stride 32 at full geometry and dilates only where the map would be smaller
    # than the 4 × 4 token grid; the cells of the layer4 map must differ from each other, and
    # so must the 16 pooled tokens (up to the cell count of the 32 × 15 smoke geometry).
    from stages.kradar.geometry import geometry as get_geometry
    from stages.nn.radar_encoder import auto_output_stride, layer4_shape

    g = get_geometry(geometry)
    shape = (g.n_range, g.n_azimuth)
    assert auto_output_stride(shape, (4, 4)) == stride
    assert layer4_shape(shape, stride) == cells
    enc = RadarEncoder(5, output_stride=stride).eval()
    with torch.no_grad():
        x = torch.randn(1, 5, *shape)
        fmap = enc.feature_map(x)[0].flatten(1).T              # (cells, 512)
        tokens = enc(x)[0]
    assert fmap.shape[0] == cells[0] * cells[1]
    assert len(torch.unique(fmap.round(decimals=4), dim=0)) == cells[0] * cells[1]
    assert len(torch.unique(tokens.round(decimals=4), dim=0)) == min(16, cells[0] * cells[1])


def test_grid_and_query_count_are_configurable():
    with torch.no_grad():
        assert RadarEncoder(5, "avg", grid=(8, 4)).eval()(torch.randn(1, 5, 256, 107)).shape == (1, 32, 512)
        assert RadarEncoder(5, "xattn", n_queries=8).eval()(torch.randn(1, 5, 64, 27)).shape == (1, 8, 512)


def test_position_embedding_depends_on_position():
    pe = PositionEmbedding(128)
    coords = pe.coordinates(4, 3, torch.device("cpu"), torch.float32)
    assert coords.shape == (1, 2, 4, 3)
    assert 0 < coords.min() and coords.max() < 1
    out = pe(torch.zeros(1, 128, 4, 3))
    assert not torch.allclose(out[..., 0, 0], out[..., 3, 2])  # different cells, different codes


def test_wrong_channel_count_is_a_clear_error():
    with pytest.raises(ValueError, match=r"expects \(B, 5, R, A\)"):
        RadarEncoder(5)(torch.randn(1, 66, 64, 27))
    with pytest.raises(ValueError, match="unknown pool"):
        RadarEncoder(5, pool="max")


def test_projector_output_norm_switch():
    x = torch.randn(3, 16, 512) * 10
    ln = Projector(512, 64, "layernorm")(x)
    raw = Projector(512, 64, "none")(x)
    # LayerNorm output: zero mean, unit variance per token, so L2 norm ≈ sqrt(H) = 8.
    assert torch.allclose(ln.norm(dim=-1), torch.full((3, 16), 8.0), atol=1e-2)
    assert not torch.allclose(raw.norm(dim=-1), torch.full((3, 16), 8.0), atol=1.0)


def test_camera_encoder_shapes():
    with torch.no_grad():
        assert CameraEncoder("avg").eval()(torch.randn(2, 3, 90, 160)).shape == (2, 16, 512)
        assert CameraEncoder("xattn").eval()(torch.randn(2, 3, 90, 160)).shape == (2, 32, 512)
