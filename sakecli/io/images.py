"""A folder of images as points: one image a row (float32 in [0, 1]), files in sorted name order.

Shared by the whole load (:func:`sakecli.io.loaders.load_images`) and the lazy row source of
:mod:`sakecli.io.sources`, so both give the same numbers.
"""

import glob
import os

import numpy as np

from ..errors import DataError

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


def list_images(folder):
    """Image files (regular files, or links to them) of a folder, sorted by name."""
    if not os.path.isdir(folder):
        raise DataError(f"image folder '{folder}' does not exist (data.images)")
    files = sorted(
        p for p in glob.glob(os.path.join(folder, "*")) if p.lower().endswith(IMAGE_EXTENSIONS) and os.path.isfile(p)
    )
    if not files:
        raise DataError(f"image folder '{folder}' holds no PNG/JPEG/TIFF images")
    return files


def read_image(path):
    """The pixels of one image file as an array (a DataError when it cannot be decoded)."""
    import imageio.v3 as iio

    try:
        return np.asarray(iio.imread(path))
    except Exception as exc:  # imageio raises many types
        raise DataError(f"cannot read image '{path}': {exc}") from None


def image_row(img, path, first, folder, first_name):
    """One decoded image as a float32 row in [0, 1]; a DataError when its shape is not ``first``'s."""
    if img.shape != first:
        raise DataError(
            f"images in '{folder}' differ in size or channels: '{first_name}' is {first}, "
            f"'{os.path.basename(path)}' is {img.shape}; resize them to one size"
        )
    scale = 1.0 / np.iinfo(img.dtype).max if np.issubdtype(img.dtype, np.integer) else 1.0
    return img.reshape(-1).astype(np.float32) * np.float32(scale)


class ImageFolder:
    """The (n, H*W*C) float32 matrix of a folder's images, decoded when rows are asked for.

    Rows are ``folder[a:b]`` (consecutive) or :meth:`rows` (any list); every image must have the first
    one's shape (checked as it is read, with the whole load's message).
    """

    def __init__(self, folder):
        self.folder = folder
        self.files = list_images(folder)
        self.first = read_image(self.files[0]).shape
        self.shape = (len(self.files), int(np.prod(self.first)))
        self.dtype = np.dtype(np.float32)

    def rows(self, rows):
        """(len(rows), D) float32 of the images ``rows`` (int array)."""
        out = np.empty((len(rows), self.shape[1]), np.float32)
        first_name = os.path.basename(self.files[0])
        for i, r in enumerate(rows):
            path = self.files[int(r)]
            out[i] = image_row(read_image(path), path, self.first, self.folder, first_name)
        return out

    def __getitem__(self, key):
        start, stop, _ = key.indices(self.shape[0])
        return self.rows(range(start, max(start, stop)))
