"""Match a query's descriptors with a map frame's: nearest neighbours, ratio test, mutual check.

A query keypoint's nearest map descriptor is kept when it is closer than ``ratio`` times the
second nearest (Lowe's test) and, with ``mutual``, when the query keypoint is in turn the map
descriptor's nearest. The query is matched with each retrieved map frame on its own (a 3D
point seen by two map frames would otherwise fail the ratio test against itself), and the
correspondences of all frames are pooled for PnP.

Which function to use: :func:`match_frame`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["MatchOptions", "match_frame"]


@dataclass(frozen=True)
class MatchOptions:
    """Lowe's ``ratio`` test, and the ``mutual`` check (each match is the nearest both ways)."""

    ratio: float = 0.8
    mutual: bool = True


_MATCHERS: dict[int, cv2.BFMatcher] = {}


def match_frame(
    query: np.ndarray, reference: np.ndarray, norm: int, options: MatchOptions
) -> tuple[np.ndarray, np.ndarray]:
    """``(query rows, reference rows)`` of the accepted matches, int64 each."""
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    if len(query) < 1 or len(reference) < 2:
        return empty
    matcher = _MATCHERS.setdefault(norm, cv2.BFMatcher(norm))
    q = query.astype(np.float32) if norm == cv2.NORM_L2 else query
    r = reference.astype(np.float32) if norm == cv2.NORM_L2 else reference
    knn = matcher.knnMatch(q, r, k=2)
    qi, ri = [], []
    for pair in knn:
        if len(pair) == 2 and pair[0].distance < options.ratio * pair[1].distance:
            qi.append(pair[0].queryIdx)
            ri.append(pair[0].trainIdx)
    if not qi:
        return empty
    qa, ra = np.array(qi, np.int64), np.array(ri, np.int64)
    if options.mutual:
        back = matcher.match(r, q)
        nearest = np.full(len(r), -1, np.int64)
        for m in back:
            nearest[m.queryIdx] = m.trainIdx
        keep = nearest[ra] == qa
        qa, ra = qa[keep], ra[keep]
    return qa, ra
