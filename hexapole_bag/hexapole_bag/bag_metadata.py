"""rosbag2's metadata.yaml, versions 4 to 9: parse it with clear errors, write version 9. No rclpy.

What changed between the versions (rosbag2_storage's yaml.hpp; rosbags' reader
lists the same history):

| version | change |
| --- | --- |
| 4 | `offered_qos_profiles` per topic (a YAML *string*, enums as integers) |
| 5 | `files`: path, starting_time, duration, message_count per file |
| 6 | `custom_data` (string to string) |
| 7 | `type_description_hash` per topic (RIHS01) |
| 8 | `ros_distro` |
| 9 | `offered_qos_profiles` as a YAML *list*, enums as lower-case names |

Older versions (1-3, no QoS) are read too; missing fields take rosbag2's
defaults. QoS that cannot be parsed is reported (TopicMetadata.qos_problem),
never a reason not to read the topic.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path

from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from ruamel.yaml import YAML

METADATA_FILE = "metadata.yaml"
WRITTEN_VERSION = 9  # rosbag2 Jazzy
STORAGE_IDS = ("mcap", "sqlite3")


class MetadataError(ValueError):
    """metadata.yaml cannot be used; the message names the file and what is wrong."""


@dataclass
class TopicMetadata:
    name: str
    msgtype: str
    message_count: int = 0
    serialization_format: str = "cdr"
    offered_qos: list[Qos] = field(default_factory=list)
    type_hash: str = ""
    qos_problem: str = ""  # why offered_qos could not be parsed (then it is empty)


@dataclass
class FileMetadata:
    path: str
    start_ns: int
    duration_ns: int
    message_count: int


@dataclass
class BagMetadata:
    version: int
    storage_id: str
    relative_file_paths: list[str]
    start_ns: int
    duration_ns: int
    message_count: int
    topics: list[TopicMetadata]
    compression_format: str = ""
    compression_mode: str = ""  # "", "file" (whole files .zstd) or "message"
    files: list[FileMetadata] = field(default_factory=list)
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str = ""


def parse_offered_qos(value) -> tuple[list[Qos], str]:
    """QoS of either rosbag2 format (string with integer enums, or list with names) -> (profiles, problem)."""
    if value in (None, "", []):
        return [], ""
    try:
        return list(parse_qos(value)), ""
    except Exception as error:  # noqa: BLE001 - any malformed entry: the QoS is lost, the topic is not
        return [], f"offered_qos_profiles unreadable ({type(error).__name__}: {error})"


def _int(value, what: str, file: Path) -> int:
    try:
        return int(value)
    except (TypeError, ValueError):
        raise MetadataError(f"{file}: {what} is not an integer ({value!r})") from None


def _nested_int(mapping, key: str, what: str, file: Path) -> int:
    if mapping is None:
        return 0
    if not isinstance(mapping, dict):
        raise MetadataError(f"{file}: {what} is not a mapping ({mapping!r})")
    return _int(mapping.get(key, 0), what, file)


def load_metadata(directory: str | Path) -> BagMetadata:
    """Parse `<directory>/metadata.yaml`; MetadataError naming the file for anything unusable."""
    file = Path(directory) / METADATA_FILE
    try:
        text = file.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise MetadataError(f"{file}: cannot be read ({error})") from None
    try:
        document = YAML(typ="safe").load(text)
    except Exception as error:  # noqa: BLE001 - ruamel raises many kinds of YAML errors
        raise MetadataError(f"{file}: not valid YAML ({type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''})") from None
    info = document.get("rosbag2_bagfile_information") if isinstance(document, dict) else None
    if not isinstance(info, dict):
        raise MetadataError(f"{file}: no rosbag2_bagfile_information mapping (not rosbag2 metadata)")
    version = _int(info.get("version"), "version", file)
    storage_id = str(info.get("storage_identifier") or "")
    if storage_id not in STORAGE_IDS:
        raise MetadataError(f"{file}: unknown storage_identifier {storage_id!r} (this reader knows {', '.join(STORAGE_IDS)})")
    paths = info.get("relative_file_paths") or []
    if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        raise MetadataError(f"{file}: relative_file_paths is not a list of file names")
    topics = []
    for entry in info.get("topics_with_message_count") or []:
        meta = entry.get("topic_metadata") if isinstance(entry, dict) else None
        if not isinstance(meta, dict) or not meta.get("name") or not meta.get("type"):
            raise MetadataError(f"{file}: a topics_with_message_count entry without topic_metadata name and type ({entry!r})")
        qos, problem = parse_offered_qos(meta.get("offered_qos_profiles"))
        topics.append(TopicMetadata(str(meta["name"]), str(meta["type"]), _int(entry.get("message_count", 0), "message_count", file),
                                    str(meta.get("serialization_format") or "cdr"), qos,
                                    str(meta.get("type_description_hash") or ""), problem))
    files = []
    for entry in info.get("files") or []:
        if not isinstance(entry, dict) or not isinstance(entry.get("path"), str):
            raise MetadataError(f"{file}: a files entry without a path ({entry!r})")
        files.append(FileMetadata(entry["path"], _nested_int(entry.get("starting_time"), "nanoseconds_since_epoch", "starting_time", file),
                                  _nested_int(entry.get("duration"), "nanoseconds", "duration", file),
                                  _int(entry.get("message_count", 0), "message_count", file)))
    custom = info.get("custom_data") or {}
    if not isinstance(custom, dict):
        raise MetadataError(f"{file}: custom_data is not a mapping")
    return BagMetadata(version, storage_id, list(paths),
                       _nested_int(info.get("starting_time"), "nanoseconds_since_epoch", "starting_time", file),
                       _nested_int(info.get("duration"), "nanoseconds", "duration", file),
                       _int(info.get("message_count", 0), "message_count", file), topics,
                       str(info.get("compression_format") or ""), str(info.get("compression_mode") or "").lower(), files,
                       {str(k): str(v) for k, v in custom.items()}, str(info.get("ros_distro") or ""))


def dump_metadata(meta: BagMetadata) -> str:
    """metadata.yaml text in version 9, the layout rosbag2 Jazzy writes."""
    def time(ns: int) -> dict:
        return {"nanoseconds_since_epoch": ns}

    document = {"rosbag2_bagfile_information": {
        "version": WRITTEN_VERSION,
        "storage_identifier": meta.storage_id,
        "duration": {"nanoseconds": meta.duration_ns},
        "starting_time": time(meta.start_ns),
        "message_count": meta.message_count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype, "serialization_format": t.serialization_format,
                                "offered_qos_profiles": dump_qos_v9(list(t.offered_qos)),
                                "type_description_hash": t.type_hash},
             "message_count": t.message_count} for t in meta.topics],
        "compression_format": meta.compression_format,
        "compression_mode": meta.compression_mode,
        "relative_file_paths": list(meta.relative_file_paths),
        "files": [{"path": f.path, "starting_time": time(f.start_ns), "duration": {"nanoseconds": f.duration_ns},
                   "message_count": f.message_count} for f in meta.files],
        "custom_data": dict(meta.custom_data),
        "ros_distro": meta.ros_distro,
    }}
    stream = StringIO()
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    yaml.width = 4096
    yaml.sort_base_mapping_type_on_output = False
    yaml.dump(document, stream)
    return stream.getvalue()


def write_metadata(directory: str | Path, meta: BagMetadata) -> Path:
    """Write metadata.yaml atomically (a temporary file renamed over it)."""
    file = Path(directory) / METADATA_FILE
    tmp = file.with_suffix(".yaml.tmp")
    tmp.write_text(dump_metadata(meta))
    tmp.replace(file)
    return file


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int
    offered_qos: list[Qos]
    type_hash: str = ""
    definition: str | None = ""  # ros2msg schema text; None when the storage has no definition at all
    notes: list[str] = field(default_factory=list)  # QoS differences, unreadable QoS, type mismatches


def format_time(ns: int) -> str:
    """Nanoseconds as seconds with nine decimals, exactly (no float)."""
    sign = "-" if ns < 0 else ""
    return f"{sign}{abs(ns) // 1_000_000_000}.{abs(ns) % 1_000_000_000:09d}"
