import struct

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage, Image

from loopy_msgs_py.conversions import ConversionError
from loopy_msgs_py.conversions import image as conv

rng = np.random.default_rng(0)


@pytest.mark.parametrize('encoding,dtype,shape', [
    ('rgb8', np.uint8, (7, 5, 3)), ('bgr8', np.uint8, (7, 5, 3)), ('mono8', np.uint8, (7, 5)),
    ('16UC1', np.uint16, (7, 5)), ('32FC1', np.float32, (7, 5))])
def test_image_round_trip(encoding, dtype, shape):
    arr = (rng.random(shape) * 200).astype(dtype)
    msg = conv.numpy_to_image(arr, encoding, frame_id='cam')
    assert msg.step == shape[1] * (3 if len(shape) == 3 else 1) * np.dtype(dtype).itemsize
    back = conv.image_to_numpy(msg)
    assert back.dtype == dtype and back.shape == shape
    np.testing.assert_array_equal(back, arr)


def test_colour_encodings_give_rgb():
    rgb = rng.integers(0, 255, (4, 6, 3), dtype=np.uint8)
    np.testing.assert_array_equal(conv.image_to_rgb(conv.numpy_to_image(rgb, 'rgb8')), rgb)
    np.testing.assert_array_equal(conv.image_to_rgb(conv.numpy_to_image(rgb[..., ::-1].copy(), 'bgr8')), rgb)
    grey = rgb[..., 0].copy()
    assert (conv.image_to_rgb(conv.numpy_to_image(grey, 'mono8')) == grey[..., None]).all()
    alpha = rng.integers(0, 255, (4, 6, 1), dtype=np.uint8)
    np.testing.assert_array_equal(conv.image_to_rgb(conv.numpy_to_image(np.concatenate([rgb, alpha], 2), 'rgba8')),
                                  rgb)
    np.testing.assert_array_equal(
        conv.image_to_rgb(conv.numpy_to_image(np.concatenate([rgb[..., ::-1], alpha], 2), 'bgra8')), rgb)


@pytest.mark.parametrize('encoding,to_yuv', [
    ('yuv422', cv2.COLOR_RGB2YUV_UYVY), ('uyvy', cv2.COLOR_RGB2YUV_UYVY),
    ('yuv422_yuy2', cv2.COLOR_RGB2YUV_YUYV), ('yuyv', cv2.COLOR_RGB2YUV_YUYV)])
def test_yuv422_camera_encodings_give_rgb(encoding, to_yuv):
    """Pixel pairs share their chroma in 4:2:2, so an image of equal horizontal pairs survives the trip; a
    swapped byte order (UYVY read as YUYV) would not."""
    rgb = np.repeat(rng.integers(30, 220, (4, 3, 3), dtype=np.uint8), 2, axis=1)
    msg = conv.numpy_to_image(cv2.cvtColor(rgb, to_yuv), encoding)
    assert msg.step == 2 * rgb.shape[1]
    assert np.abs(conv.image_to_rgb(msg).astype(int) - rgb).max() <= 3
    odd = conv.numpy_to_image(np.zeros((2, 3, 2), np.uint8), encoding)
    with pytest.raises(ConversionError, match='odd width'):
        conv.image_to_rgb(odd)


def test_padded_rows_and_big_endian():
    arr = np.arange(12, dtype=np.uint16).reshape(3, 4) * 300
    msg = Image(height=3, width=4, encoding='16UC1', is_bigendian=1, step=12)
    rows = [arr[r].astype('>u2').tobytes() + b'\0\0\0\0' for r in range(3)]
    msg.data = b''.join(rows)
    np.testing.assert_array_equal(conv.image_to_numpy(msg), arr)


def test_depth_conventions_rep118():
    d = np.array([[0.0, 1.2345, np.nan], [2.0, np.inf, -1.0]], dtype=np.float32)
    mm = conv.depth_to_image(d, '16UC1')
    np.testing.assert_array_equal(conv.image_to_numpy(mm), [[0, 1234, 0], [2000, 0, 0]])
    np.testing.assert_allclose(conv.image_to_depth(mm), [[0, 1.234, 0], [2.0, 0, 0]], atol=1e-6)
    f = conv.depth_to_image(d, '32FC1')
    raw = conv.image_to_numpy(f)
    assert np.isnan(raw[0, 0]) and np.isnan(raw[0, 2]) and np.isnan(raw[1, 1])
    np.testing.assert_allclose(conv.image_to_depth(f), [[0, 1.2345, 0], [2.0, 0, 0]], atol=1e-6)


@pytest.mark.parametrize('mutate,match', [
    (lambda m: setattr(m, 'encoding', 'bayer_rggb8'), 'unsupported image encoding'),
    (lambda m: setattr(m, 'step', 5), 'step'),
    (lambda m: setattr(m, 'data', bytes(10)), 'bytes, expected'),
    (lambda m: setattr(m, 'height', 0), 'empty size'),
    (lambda m: setattr(m, 'step', 13), 'multiple of the pixel size'),
])
def test_malformed_images_rejected(mutate, match):
    msg = conv.numpy_to_image(np.zeros((3, 4), np.uint16), '16UC1')
    mutate(msg)
    with pytest.raises(ConversionError, match=match):
        conv.image_to_numpy(msg)


def test_wrong_array_for_encoding_rejected():
    with pytest.raises(ConversionError):
        conv.numpy_to_image(np.zeros((3, 4), np.uint8), 'rgb8')
    with pytest.raises(ConversionError):
        conv.numpy_to_image(np.zeros((3, 4), np.float64), '32FC1')
    with pytest.raises(ConversionError, match='not a depth encoding'):
        conv.image_to_depth(conv.numpy_to_image(np.zeros((3, 4, 3), np.uint8), 'rgb8'))


@pytest.mark.parametrize('fmt', ['png', 'jpeg'])
def test_compressed_colour_round_trip(fmt):
    yy, xx = np.mgrid[0:48, 0:64]
    rgb = np.stack([xx * 4, yy * 5, (xx + yy) * 2], -1).astype(np.uint8)
    msg = conv.numpy_to_compressed(rgb, fmt)
    assert fmt in msg.format
    back, enc = conv.compressed_to_numpy(msg)
    assert enc == 'rgb8' and back.shape == rgb.shape
    if fmt == 'png':
        np.testing.assert_array_equal(back, rgb)
    else:
        assert np.abs(back.astype(int) - rgb).mean() < 3


def test_compressed_depth_round_trip_16bit_png():
    mm = rng.integers(0, 10000, (30, 40)).astype(np.uint16)
    msg = conv.numpy_to_compressed(mm)
    assert msg.format == '16UC1; compressedDepth png'
    back, enc = conv.compressed_to_numpy(msg)
    assert enc == '16UC1'
    np.testing.assert_array_equal(back, mm)
    plain = CompressedImage(format='png', data=bytes(msg.data)[12:])  # without the depth header
    np.testing.assert_array_equal(conv.compressed_to_numpy(plain)[0], mm)


def test_compressed_depth_round_trip_32fc1_inverse_depth():
    """compressed_depth_image_transport's 32FC1 form: quantised inverse depth v = A / d + B in a 16-bit png,
    A and B in the header, 0 = invalid (NaN after decoding, 0 once in metres)."""
    d = rng.uniform(0.3, 6.0, (30, 40)).astype(np.float32)
    d[0, :5] = np.nan
    d[1, :5] = 0.0
    msg = conv.numpy_to_compressed(d)
    assert msg.format == '32FC1; compressedDepth png'
    back, enc = conv.compressed_to_numpy(msg)
    assert enc == '32FC1' and np.isnan(back[:2, :5]).all()
    ok = np.isfinite(d) & (d > 0)
    a = struct.unpack('<iff', bytes(msg.data)[:12])[1]
    assert (np.abs(back[ok] - d[ok]) <= d[ok] ** 2 / (2 * a) + 1e-5).all()   # half the step d^2 / A
    metres = conv.message_to_depth(msg)
    assert (metres[:2, :5] == 0).all() and np.abs(metres[ok] - d[ok]).max() < 0.01
    with pytest.raises(ConversionError, match='quantisation header'):
        conv.compressed_to_numpy(CompressedImage(format='32FC1; compressedDepth png', data=bytes(msg.data)[12:]))


def test_raw_and_compressed_messages_decode_alike():
    yy, xx = np.mgrid[0:24, 0:32]
    rgb = np.stack([xx * 4, yy * 5, (xx + yy) * 2], -1).astype(np.uint8)
    np.testing.assert_array_equal(conv.message_to_rgb(conv.numpy_to_compressed(rgb, 'png')),
                                  conv.message_to_rgb(conv.numpy_to_image(rgb, 'rgb8')))
    mm = rng.integers(1, 8000, (24, 32)).astype(np.uint16)
    np.testing.assert_array_equal(conv.message_to_depth(conv.numpy_to_compressed(mm)),
                                  conv.message_to_depth(conv.numpy_to_image(mm, '16UC1')))
    with pytest.raises(ConversionError, match='is depth, not colour'):
        conv.message_to_rgb(conv.numpy_to_compressed(mm.astype(np.float32) / 1000))


def test_corrupt_compressed_rejected():
    with pytest.raises(ConversionError):
        conv.compressed_to_numpy(CompressedImage(format='jpeg', data=b'not an image at all'))
    good = bytes(conv.numpy_to_compressed(np.zeros((8, 8, 3), np.uint8), 'png').data)
    with pytest.raises(ConversionError):
        conv.compressed_to_numpy(CompressedImage(format='png', data=good[:20]))
