"""What a recording holds, in the console's terms: ``info FILE`` (``mcap info``, for an operator).

From the file's index alone (console.recording.index): its length, start,
topics with their counts and rates, whether the recorder finished it or it
was cut off (and where), and the robot and attachment of its metadata. A
record for ``--json`` and the lines a person reads.
"""

from __future__ import annotations

import datetime

from console.recording.index import RecordingIndex
from console.view.session_time import clock_text


def info_record(index: RecordingIndex) -> dict:
    """The recording as one JSON-able record (seconds, bytes, UTC ISO 8601 times)."""
    duration_s = max(0.0, index.duration_s)
    topics = []
    for channel_id, channel in sorted(index.channels.items()):
        count = index.message_counts.get(channel_id, 0)
        topics.append(
            {
                "topic": channel.topic,
                "schema": index.schema_name(channel),
                "encoding": channel.message_encoding,
                "messages": count,
                "rate_hz": round(count / duration_s, 3) if duration_s > 0 else None,
            }
        )
    cut = index.cut
    cut_off = None
    if cut is not None:
        last = cut.last_message_ns if cut.last_message_ns is not None else index.start_ns
        cut_off = {
            "at_s": round((last - index.start_ns) / 1e9, 3),
            "readable_bytes": cut.at_byte,
            "file_bytes": cut.size_bytes,
        }
    session = index.metadata.get("session", {})
    return {
        "path": str(index.path),
        "bytes": index.size_bytes,
        "complete": index.complete,
        "cut_off": cut_off,
        "start_utc": _utc(index.start_ns) if index.message_counts else None,
        "end_utc": _utc(index.end_ns) if index.message_counts else None,
        "duration_s": round(duration_s, 3),
        "messages": sum(index.message_counts.values()),
        "chunks": len(index.chunks),
        "robot": session.get("robot"),
        "attachment": session.get("attachment") or None,
        "simulated": session.get("simulated") == "true" if "simulated" in session else None,
        "software": session.get("software"),
        "library": index.header.library,
        "profile": index.header.profile,
        "metadata": index.metadata,
        "attachments": sorted(index.attachments),
        "topics": topics,
    }


def _utc(time_ns: int) -> str:
    moment = datetime.datetime.fromtimestamp(time_ns / 1e9, datetime.UTC)
    return moment.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def info_lines(record: dict) -> list[str]:
    """The record as a person reads it."""
    if record["complete"]:
        state = "finished by the recorder (indexed)"
    else:
        cut = record["cut_off"]
        state = (
            f"CUT OFF at {clock_text(cut['at_s'])} (the recorder never finished it): it plays "
            f"up to there; readable to byte {cut['readable_bytes']:,} of {cut['file_bytes']:,}"
        )
    lines = [
        f"{record['path']}: {record['bytes'] / 1e6:,.1f} MB, {state}",
        f"  start      {record['start_utc'] or '-'}",
        f"  duration   {clock_text(record['duration_s'])} ({record['duration_s']:g} s), "
        f"{record['messages']:,} messages in {record['chunks']:,} chunks",
        f"  robot      {record['robot'] or '-'}",
        f"  attachment {record['attachment'] or '- (not recorded)'}",
    ]
    if record["simulated"] is not None:
        lines.append(f"  simulated  {'yes' if record['simulated'] else 'no (a live robot)'}")
    lines.append(f"  software   {record['software'] or record['library'] or '-'}")
    if record["attachments"]:
        lines.append(f"  files      {', '.join(record['attachments'])}")
    lines.append("  topics")
    width = max([len(t["topic"]) for t in record["topics"]] + [5])
    schema_width = max([len(t["schema"]) for t in record["topics"]] + [6])
    for t in record["topics"]:
        rate = "-" if t["rate_hz"] is None else f"{t['rate_hz']:.1f} Hz"
        lines.append(
            f"    {t['topic']:<{width}}  {t['schema']:<{schema_width}}  {t['encoding']:<8}  "
            f"{t['messages']:>9,}  {rate:>9}"
        )
    return lines
