"""bag_player node: placeholder until the player lands (issue 4)."""

from __future__ import annotations


def main(args: list[str] | None = None) -> None:
    raise SystemExit('bag_player: not implemented yet')
