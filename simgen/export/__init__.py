"""Exports of built scenes to other tools' formats: COCO, the Market-1501-style ReID set, a rerun
recording."""
