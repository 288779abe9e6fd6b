"""``metadata.yaml`` of a rosbag2 directory (format version 9, as ROS 2 Jazzy writes it)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from creps_ros.bag.errors import BagError
from creps_ros.bag.qos import parse_profiles
from creps_ros.common.fileio import atomic_write_text

VERSION = 9
METADATA_FILE = "metadata.yaml"


@dataclass
class TopicMeta:
    name: str
    type: str
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    message_count: int = 0


@dataclass
class FileMeta:
    path: str
    starting_time: int = 0      # ns since epoch
    duration: int = 0           # ns
    message_count: int = 0


@dataclass
class BagMetadata:
    files: list[FileMeta] = field(default_factory=list)
    topics: list[TopicMeta] = field(default_factory=list)
    starting_time: int = 0
    duration: int = 0
    message_count: int = 0
    storage_identifier: str = "mcap"
    version: int = VERSION
    compression_format: str = ""
    compression_mode: str = ""
    custom_data: dict[str, str] | None = None
    ros_distro: str = "jazzy"

    @property
    def end_time(self) -> int:
        return self.starting_time + self.duration

    def to_dict(self) -> dict[str, Any]:
        return {"rosbag2_bagfile_information": {
            "version": self.version,
            "storage_identifier": self.storage_identifier,
            "duration": {"nanoseconds": int(self.duration)},
            "starting_time": {"nanoseconds_since_epoch": int(self.starting_time)},
            "message_count": int(self.message_count),
            "topics_with_message_count": [
                {"topic_metadata": {
                    "name": t.name, "type": t.type,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": list(t.offered_qos_profiles),
                    "type_description_hash": t.type_description_hash},
                 "message_count": int(t.message_count)} for t in self.topics],
            "compression_format": self.compression_format,
            "compression_mode": self.compression_mode,
            "relative_file_paths": [f.path for f in self.files],
            "files": [
                {"path": f.path,
                 "starting_time": {"nanoseconds_since_epoch": int(f.starting_time)},
                 "duration": {"nanoseconds": int(f.duration)},
                 "message_count": int(f.message_count)} for f in self.files],
            "custom_data": self.custom_data or None,
            "ros_distro": self.ros_distro,
        }}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    def info_yaml(self) -> str:
        """The inner mapping only, as rosbag2 stores it in the MCAP ``rosbag2`` metadata."""
        return yaml.safe_dump(self.to_dict()["rosbag2_bagfile_information"], sort_keys=False,
                              default_flow_style=False).strip()

    @classmethod
    def from_dict(cls, doc: Any, path: Path | str = METADATA_FILE) -> BagMetadata:
        try:
            info = doc["rosbag2_bagfile_information"]
            version = int(info["version"])
            topics = [TopicMeta(
                name=str(t["topic_metadata"]["name"]), type=str(t["topic_metadata"]["type"]),
                offered_qos_profiles=parse_profiles(
                    t["topic_metadata"].get("offered_qos_profiles")),
                type_description_hash=str(t["topic_metadata"].get("type_description_hash")
                                          or ""),
                serialization_format=str(t["topic_metadata"].get("serialization_format",
                                                                 "cdr")),
                message_count=int(t.get("message_count", 0)))
                for t in info.get("topics_with_message_count") or []]
            rel = [str(p) for p in info.get("relative_file_paths") or []]
            files_by_path = {str(f["path"]): FileMeta(
                path=str(f["path"]),
                starting_time=int(f["starting_time"]["nanoseconds_since_epoch"]),
                duration=int(f["duration"]["nanoseconds"]),
                message_count=int(f["message_count"])) for f in info.get("files") or []}
            files = [files_by_path.get(p, FileMeta(path=p)) for p in rel]
            return cls(
                files=files, topics=topics,
                starting_time=int(info["starting_time"]["nanoseconds_since_epoch"]),
                duration=int(info["duration"]["nanoseconds"]),
                message_count=int(info["message_count"]),
                storage_identifier=str(info["storage_identifier"]), version=version,
                compression_format=str(info.get("compression_format") or ""),
                compression_mode=str(info.get("compression_mode") or ""),
                custom_data=info.get("custom_data") or None,
                ros_distro=str(info.get("ros_distro") or ""))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise BagError(f"not a rosbag2 metadata file (bad or missing key: {exc})",
                           path) from None

    @classmethod
    def load(cls, path: Path | str) -> BagMetadata:
        path = Path(path)
        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise BagError(f"cannot read ({exc.strerror})", path) from None
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise BagError(f"not valid YAML{where}", path) from None
        return cls.from_dict(doc, path)

    def save(self, bag_dir: Path | str) -> Path:
        """Atomically (re)write ``bag_dir/metadata.yaml``."""
        path = atomic_write_text(Path(bag_dir) / METADATA_FILE, self.to_yaml())
        return path
