"""What the launcher reads of the nodes' peer guards (:mod:`.trust`) without rclpy: the console
line naming a foreign publisher, and which topics such a publisher compromises."""

from __future__ import annotations

import re
from pathlib import Path

#: what a node prints for each foreign publisher (the launcher looks for it in the node logs)
FOREIGN_MARK = "foreign publisher:"
_LINE = re.compile(re.escape(FOREIGN_MARK) + r" (\S+) on (\S+)")


def compromises(topic: str) -> bool:
    """Does a foreign publisher on ``topic`` compromise the race? Every race topic and the
    clock: yes; ``/diagnostics`` (nothing of the race reads it; its fakes are kept out of the
    recording and the live view): it is reported only."""
    return topic.rsplit("/", 1)[-1] != "diagnostics"


def scan_log(path) -> list[tuple[str, str]]:
    """``(node, topic)`` of every foreign publisher a node's log names (in order, once)."""
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return []
    return list(dict.fromkeys(_LINE.findall(text)))
