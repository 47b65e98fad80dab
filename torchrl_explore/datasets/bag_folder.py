"""ROS 2 bag folders: which storage files a bag is made of, in recording order.

``ros2 bag record`` leaves a folder, not a file: ``metadata.yaml`` and one or more storage files
(a new one at every split, ``<name>_0.mcap``, ``<name>_1.mcap``, ...). The order to read them in is
the one ``metadata.yaml`` lists under ``rosbag2_bagfile_information.relative_file_paths`` (sorting
the names would put ``_10`` before ``_2``). Everything that takes a bag takes either that folder or
one ``.mcap`` file, through :func:`bag_storage_files`.

Only MCAP storage without rosbag2's own compression is read: MCAP's chunk compression (zstd, lz4) is
inside the file and needs nothing here, while ``compression_mode: file`` / ``message`` wraps whole
files or messages in a way the MCAP reader cannot see through.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml

from .errors import DatasetError

METADATA_FILE = "metadata.yaml"


def bag_storage_files(bag: str | os.PathLike) -> list[Path]:
    """The MCAP files of a bag, in the order to read them.

    Args:
        bag: a ``ros2 bag record`` folder (``metadata.yaml`` and its storage files) or one ``.mcap`` file.

    Returns:
        ``[bag]`` for a file; for a folder, its storage files in the order of ``relative_file_paths``.

    Raises:
        DatasetError: ``bag`` does not exist; a folder has no ``metadata.yaml``, or one that is not
            YAML, names another storage than MCAP, uses rosbag2's file or message compression, lists
            no storage file, or lists one that is missing. Each names the file and the key.
    """
    bag = Path(bag)
    if bag.is_file():
        return [bag]
    if not bag.is_dir():
        raise DatasetError(f"{bag}: no such file or bag folder")
    meta = bag / METADATA_FILE
    if not meta.is_file():
        raise DatasetError(f"{bag}: a folder without {METADATA_FILE} (not a ros2 bag folder, or its recorder "
                           f"was killed before writing it: `ros2 bag reindex {bag}` rebuilds it; or pass one "
                           f"of its .mcap files)")
    try:
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
    except yaml.YAMLError as exc:
        raise DatasetError(f"{meta}: not YAML ({' '.join(str(exc).split())})") from None
    except (KeyError, TypeError):
        raise DatasetError(f"{meta}: no rosbag2_bagfile_information mapping (not a ros2 bag's metadata)") from None
    if not isinstance(info, dict):
        raise DatasetError(f"{meta}: rosbag2_bagfile_information is not a mapping")
    if (storage := info.get("storage_identifier")) != "mcap":
        raise DatasetError(f"{meta}: storage_identifier {storage!r}: only MCAP storage is read "
                           f"(`ros2 bag convert` writes an MCAP copy)")
    if (compression := info.get("compression_mode") or "none").lower() != "none":
        raise DatasetError(f"{meta}: compression_mode {compression!r} ({info.get('compression_format')!r}) is "
                           f"rosbag2's own compression, which is not read: `ros2 bag convert` writes an "
                           f"uncompressed copy (MCAP's chunk compression is fine)")
    names = info.get("relative_file_paths")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise DatasetError(f"{meta}: relative_file_paths must be a non-empty list of file names, got {names!r}")
    files = [bag / name for name in names]
    for name, path in zip(names, files):
        if not path.is_file():
            raise DatasetError(f"{meta}: storage file {name} listed in relative_file_paths is missing")
    return files


__all__ = ["METADATA_FILE", "bag_storage_files"]
