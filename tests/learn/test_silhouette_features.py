import numpy as np
import pytest

from pipeline.core.errors import PipelineError
from pipeline.learn.silhouette_features import SilhouettePreprocessor, extract_features


def _rect_masks(n_views=2, h=120, w=80):
    masks = np.zeros((1, n_views, h, w), bool)
    masks[0, 0, 30:90, 20:40] = True  # tall box 60 x 20
    masks[0, 1, 10:20, 10:70] = True  # wide box 10 x 60
    return masks


def test_layout_and_translation_invariance():
    masks = _rect_masks()
    moved = np.roll(masks, (7, -5), axis=(2, 3))
    a = extract_features(masks, size=16)
    b = extract_features(moved, size=16)
    assert a.features.shape == (1, 2 * 16 * 16)
    assert a.features.dtype == np.float32
    np.testing.assert_allclose(a.features, b.features, atol=1e-6)
    assert 0.0 <= a.features.min() and a.features.max() <= 1.0 + 1e-6


def test_scale_invariance_and_area_fraction():
    small = np.zeros((1, 1, 100, 100), bool)
    small[0, 0, 20:40, 30:50] = True
    big = np.zeros((1, 1, 400, 400), bool)
    big[0, 0, 80:160, 120:200] = True  # same shape, 4x larger: exercises the integer pre-reduction
    a = extract_features(small, size=20, margin=0.0).features
    b = extract_features(big, size=20, margin=0.0).features
    np.testing.assert_allclose(a, b, atol=0.02)
    # a filled square with no margin covers the whole output
    assert a.mean() == pytest.approx(1.0, abs=1e-6)


def test_pad_keeps_aspect_stretch_fills():
    masks = _rect_masks()
    pad = extract_features(masks, size=30, margin=0.0, aspect="pad").features.reshape(2, 30, 30)
    stretch = extract_features(masks, size=30, margin=0.0, aspect="stretch").features.reshape(2, 30, 30)
    # tall 60x20 box padded to a square: one third of the columns are covered
    assert pad[0].mean() == pytest.approx(1 / 3, abs=0.03)
    assert pad[0][:, 15].min() > 0.99 and pad[0][:, 0].max() < 0.01
    assert stretch[0].mean() == pytest.approx(1.0, abs=1e-6)
    # wide box: rows, not columns, are padded
    assert pad[1][15, :].min() > 0.99 and pad[1][0, :].max() < 0.01


def test_margin_leaves_border_empty():
    f = extract_features(_rect_masks(), size=40, margin=0.25, aspect="stretch").features.reshape(2, 40, 40)
    assert f[:, :, :4].max() == 0.0 and f[:, :4, :].max() == 0.0
    assert f[:, 20, 20].min() > 0.99


def test_empty_and_clipped_views_are_flagged():
    masks = np.zeros((2, 3, 50, 60), np.uint8)
    masks[0, 0, 10:20, 10:20] = 255
    masks[0, 1, 0:10, 30:40] = 1  # touches the top border
    masks[1, 2, 40:50, 50:60] = 1  # touches the bottom-right corner
    out = extract_features(masks, size=8)
    assert out.empty.tolist() == [[False, False, True], [True, True, False]]
    assert out.clipped.tolist() == [[False, True, False], [False, False, True]]
    assert np.all(out.features.reshape(2, 3, 64)[out.empty] == 0)


def test_views_of_different_sizes_and_float_masks():
    a = np.zeros((3, 40, 30), float)
    a[:, 5:25, 5:15] = 0.9
    b = np.zeros((3, 100, 200), bool)
    b[:, 20:60, 50:90] = True
    out = extract_features([a, b], size=10)
    assert out.features.shape == (3, 200)
    assert not out.empty.any()


def test_bad_input_raises_pipeline_error():
    with pytest.raises(PipelineError):
        extract_features(np.zeros((4, 4)), size=10)
    with pytest.raises(PipelineError):
        extract_features(_rect_masks(), aspect="squash")
    with pytest.raises(PipelineError):
        extract_features([np.zeros((2, 5, 5)), np.zeros((3, 5, 5))])


def test_preprocessor_is_callable_with_params():
    pre = SilhouettePreprocessor(size=12, margin=0.1, aspect="stretch")
    assert pre(_rect_masks()).shape == (1, pre.n_features(2))
    assert pre.get_params() == {"size": 12, "margin": 0.1, "aspect": "stretch"}
