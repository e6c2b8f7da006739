"""sensor_msgs <-> numpy: Image, CameraInfo, PointCloud2 (xyz + packed rgb).

Builders return rclpy messages and fill byte fields from buffers (an array('B') built with
frombytes), never element by element. Readers are duck-typed: they accept rclpy messages and the
message objects rosbags deserialises (whose byte fields are numpy arrays) alike.
"""
from __future__ import annotations

import array
from typing import Any

import numpy as np

from ct_capture.camera import DEPTH_SCALE_M, Intrinsics, deproject

_ENCODINGS = {  # encoding -> (dtype, channels)
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "mono8": (np.uint8, 1),
    "16UC1": (np.uint16, 1),
    "mono16": (np.uint16, 1),
    "32FC1": (np.float32, 1),
}


def _bytes_field(values: np.ndarray) -> array.array:
    """A uint8[] message field from an array's bytes (one copy, no per-element checks)."""
    out = array.array("B")
    out.frombytes(np.ascontiguousarray(values).data.cast("B"))
    return out


def _header(msg: Any, stamp: Any, frame_id: str) -> None:
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id


def image_message(pixels: np.ndarray, encoding: str, stamp: Any = None, frame_id: str = "") -> Any:
    """A sensor_msgs/Image of `pixels` ((H,W,3) uint8 for rgb8, (H,W) uint16 for 16UC1, ...)."""
    from sensor_msgs.msg import Image

    if encoding not in _ENCODINGS:
        raise ValueError(f"image encoding {encoding!r} not supported; one of {sorted(_ENCODINGS)}")
    dtype, channels = _ENCODINGS[encoding]
    expect_ndim = 3 if channels > 1 else 2
    if pixels.dtype != dtype or pixels.ndim != expect_ndim or (channels > 1 and pixels.shape[2] != channels):
        raise ValueError(f"{encoding} image needs {f'(H,W,{channels})' if channels > 1 else '(H,W)'} "
                         f"{np.dtype(dtype).name}, got {pixels.shape} {pixels.dtype}")
    msg = Image()
    _header(msg, stamp, frame_id)
    msg.height, msg.width = int(pixels.shape[0]), int(pixels.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(pixels.shape[1] * channels * np.dtype(dtype).itemsize)
    msg.data = _bytes_field(pixels.astype(np.dtype(dtype).newbyteorder("<"), copy=False))
    return msg


def color_message(color: np.ndarray, stamp: Any = None, frame_id: str = "") -> Any:
    """An rgb8 Image of an (H,W,3) uint8 RGB array."""
    return image_message(color, "rgb8", stamp, frame_id)


def depth_message(depth: np.ndarray, stamp: Any = None, frame_id: str = "") -> Any:
    """A 16UC1 Image of an (H,W) uint16 depth array (millimetres)."""
    return image_message(depth, "16UC1", stamp, frame_id)


def image_to_numpy(msg: Any) -> np.ndarray:
    """The pixels of an Image message: (H,W,C) for multi-channel encodings, (H,W) otherwise."""
    if msg.encoding not in _ENCODINGS:
        raise ValueError(f"image encoding {msg.encoding!r} not supported; one of {sorted(_ENCODINGS)}")
    dtype, channels = _ENCODINGS[msg.encoding]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    raw = np.frombuffer(memoryview(msg.data).cast("B") if not isinstance(msg.data, np.ndarray) else msg.data,
                        dtype=np.uint8)
    row_bytes = msg.width * channels * dt.itemsize
    if msg.step < row_bytes or raw.size < msg.step * msg.height:
        raise ValueError(f"image {msg.width}x{msg.height} {msg.encoding}: step {msg.step} / data size {raw.size} "
                         f"too small")
    rows = raw[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(dt).astype(dtype, copy=False)
    shape = (msg.height, msg.width, channels) if channels > 1 else (msg.height, msg.width)
    return pixels.reshape(shape)


def color_from_image(msg: Any) -> np.ndarray:
    """(H,W,3) uint8 RGB from an rgb8 (or bgr8) Image."""
    pixels = image_to_numpy(msg)
    if msg.encoding == "bgr8":
        return np.ascontiguousarray(pixels[:, :, ::-1])
    if msg.encoding != "rgb8":
        raise ValueError(f"colour image must be rgb8 or bgr8, got {msg.encoding!r}")
    return pixels


def depth_from_image(msg: Any) -> np.ndarray:
    """(H,W) uint16 millimetres from a 16UC1 Image."""
    if msg.encoding not in ("16UC1", "mono16"):
        raise ValueError(f"depth image must be 16UC1, got {msg.encoding!r}")
    return image_to_numpy(msg)


def camera_info_message(intrinsics: Intrinsics, stamp: Any = None, frame_id: str = "") -> Any:
    """A sensor_msgs/CameraInfo of the intrinsics (K, P, D, R = identity), like realsense-ros."""
    from sensor_msgs.msg import CameraInfo

    msg = CameraInfo()
    _header(msg, stamp, frame_id)
    msg.width, msg.height = intrinsics.width, intrinsics.height
    msg.distortion_model = intrinsics.ros_distortion_model
    msg.d = [float(c) for c in intrinsics.distortion_coeffs]
    fx, fy, cx, cy = (float(v) for v in (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy))
    msg.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def intrinsics_from_camera_info(msg: Any, depth_scale: float = DEPTH_SCALE_M) -> Intrinsics:
    """Intrinsics from a CameraInfo (distortion model "none" when all coefficients are zero)."""
    k = [float(v) for v in msg.k]
    d = tuple(float(v) for v in msg.d)
    if msg.distortion_model == "equidistant":
        model = "kannala_brandt4"
    elif any(d):
        model = "brown_conrady"
    else:
        model = "none"
    return Intrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5], model, d or (0.0,) * 5, depth_scale)


_POINT_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])


def pointcloud_message(depth: np.ndarray, color: np.ndarray, intrinsics: Intrinsics, stamp: Any = None,
                       frame_id: str = "", stride: int = 1) -> Any:
    """An unorganised PointCloud2 (x, y, z float32 metres + rgb packed like PCL) of the valid depth pixels."""
    from sensor_msgs.msg import PointCloud2, PointField

    points, pixels = deproject(depth, intrinsics, stride, dtype=np.float32)
    rgb = color[pixels[:, 0], pixels[:, 1]]
    cloud = np.empty(len(points), dtype=_POINT_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = points[:, 0], points[:, 1], points[:, 2]
    cloud["rgb"] = (rgb[:, 0].astype(np.uint32) << 16) | (rgb[:, 1].astype(np.uint32) << 8) | rgb[:, 2]
    msg = PointCloud2()
    _header(msg, stamp, frame_id)
    msg.height, msg.width = 1, len(cloud)
    msg.fields = [PointField(name=n, offset=o, datatype=PointField.FLOAT32, count=1)
                  for n, o in (("x", 0), ("y", 4), ("z", 8), ("rgb", 12))]
    msg.is_bigendian = False
    msg.point_step = _POINT_DTYPE.itemsize
    msg.row_step = msg.point_step * msg.width
    msg.is_dense = True
    msg.data = _bytes_field(cloud.view(np.uint8))
    return msg


def pointcloud_to_numpy(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """(N,3) float64 xyz metres and (N,3) uint8 RGB from a PointCloud2 written by pointcloud_message."""
    names = [f.name for f in msg.fields]
    if names[:4] != ["x", "y", "z", "rgb"] or msg.point_step != _POINT_DTYPE.itemsize:
        raise ValueError(f"point cloud layout {names} / point_step {msg.point_step} is not x,y,z,rgb float32")
    raw = np.frombuffer(msg.data if isinstance(msg.data, np.ndarray) else memoryview(msg.data).cast("B"),
                        dtype=np.uint8)
    cloud = raw[: msg.width * msg.height * msg.point_step].view(_POINT_DTYPE)
    xyz = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1).astype(np.float64)
    packed = cloud["rgb"]
    rgb = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)
    return xyz, rgb
