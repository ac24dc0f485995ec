"""Recover a killed or damaged recording: the intact part of each .mcap (mcap_scan) rewritten as a new, complete bag
(bag_writer); and the command line of `scripts/record --recover` and bag inspection (`info`). No rclpy."""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

from .bag_metadata import TopicInfo
from .bag_reader import BagReadError, format_info, open_info, storage_files
from .bag_writer import BagSummary, BagWriter, UnknownType
from .cli_signals import quiet_exit_on_signals
from .mcap_scan import DroppedRange, ScanResult, scan
from .msg_types import MessageTypes

__all__ = ["DroppedRange", "RecoveryReport", "ScanResult", "format_recovery", "main", "recover", "scan", "summarize"]
log = logging.getLogger("hexapole_bag")


# --- recovery -----------------------------------------------------------------------------

@dataclass
class RecoveryReport:
    source: Path
    scans: list[ScanResult]

    @property
    def kept(self) -> int:
        return sum(len(s.messages) for s in self.scans)

    @property
    def dropped_messages(self) -> int | None:
        counts = [s.dropped_messages for s in self.scans]
        return None if any(c is None for c in counts) else sum(counts)


def recover(source: str | Path, destination: str | Path, types: MessageTypes | None = None,
            **writer_options) -> tuple[RecoveryReport, BagSummary]:
    """Rewrite every intact message of every .mcap of `source` (a bag directory or a file) as a new bag."""
    source = Path(source)
    if not source.exists():
        raise BagReadError(source, "no such file or directory")
    files = [p for p in storage_files(source) if p.suffix == ".mcap"]
    if not files:
        raise BagReadError(source, "no .mcap file to recover")
    empty = [f for f in files if f.stat().st_size == 0]
    if empty and len(empty) == len(files):
        raise BagReadError(empty[0], "zero-length file: nothing to recover")
    scans = [scan(f) for f in files]
    report = RecoveryReport(source, scans)
    types = types or MessageTypes()
    topics: dict[str, TopicInfo] = {}
    for s in scans:
        for name, info in s.topics.items():
            topics.setdefault(name, info)
    with BagWriter(destination, types, **writer_options) as writer:
        writer.set_custom_data("hexapole.recovered_from", ", ".join(str(f) for f in files))
        writer.set_custom_data("hexapole.recovery", summarize(report))
        connections, skipped = {}, {}
        for topic, info in topics.items():
            if info.msgtype not in types.store.fielddefs and info.definition is not None:
                types.register_definition(info.msgtype, info.definition)
            try:
                connections[topic] = writer.add_topic(topic, info.msgtype, info.offered_qos)
            except UnknownType:
                skipped[topic] = info.msgtype
        if skipped:
            log.warning("%s: not recovered, unknown message types: %s", source,
                        ", ".join(f"{t} ({m})" for t, m in sorted(skipped.items())))
        merged = sorted((m for s in scans for m in s.messages), key=lambda m: m[1])
        for topic, timestamp, data in merged:
            if topic in connections:
                writer.write(connections[topic], timestamp, data)
        summary = writer.close()
    return report, summary


def summarize(report: RecoveryReport) -> str:
    dropped = report.dropped_messages
    ranges = sum(len(s.dropped) for s in report.scans)
    return (f"kept {report.kept} messages; dropped {dropped if dropped is not None else 'an unknown number of'} messages "
            f"in {ranges} byte range(s)")


def format_recovery(report: RecoveryReport, summary: BagSummary) -> str:
    lines = [f"scanned {s.path}: {s.describe()}" for s in report.scans]
    lines.append(summarize(report))
    lines.append(f"wrote {summary.path}: {sum(summary.counts.values())} messages")
    return "\n".join(lines)


def main(argv=None) -> int:
    quiet_exit_on_signals()
    parser = argparse.ArgumentParser(description="Inspect a rosbag2 bag, or recover a killed or damaged recording.")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("info", help="topics, types, counts, QoS, time span").add_argument("bag")
    rec = sub.add_parser("recover", help="rewrite the intact part of a damaged or unclosed bag as a new bag")
    rec.add_argument("bag")
    rec.add_argument("output")
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            print(format_info(open_info(args.bag)))
        else:
            report, summary = recover(args.bag, args.output)
            print(format_recovery(report, summary))
    except BagReadError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
