"""Building the online SLAM hook with loop closure (adapter: loads the bag-of-words vocabulary file).

``build_slam_hook(cfg.slam, ...)`` returns :class:`companion.slam.online_slam.OnlineSlam`, wrapped
in :class:`companion.slam.online_loop_closure.LoopClosingSlam` when ``slam.loop_closure.enabled``
(and not localising in a loaded map).
"""

from __future__ import annotations

from typing import Callable

from companion.slam.multilayer_map import MultiLayerMap


def build_slam_hook(cfg, layers: MultiLayerMap | None = None, localise_only: bool = False,
                    floor_elevation: Callable[[int], float] | None = None, clock: Callable[[], float] | None = None,
                    vocabulary=None):
    """The SLAM hook for ``cfg`` (a ``SlamConfig``); ``clock`` times the closures (e.g.
    ``time.thread_time``; None: not timed); ``vocabulary`` overrides ``loop_closure.vocabulary_file``."""
    from companion.slam.online_slam import OnlineSlam

    slam = OnlineSlam(cfg, layers, localise_only=localise_only, floor_elevation=floor_elevation)
    lc = cfg.loop_closure
    if not lc.enabled or localise_only:
        return slam
    from companion.slam.online_loop_closure import LoopClosingSlam

    if vocabulary is None and lc.visual:
        from companion.slam.vocabulary_file import load_vocabulary

        vocabulary = load_vocabulary(lc.vocabulary_file or None)
    return LoopClosingSlam(slam, lc, vocabulary, clock)
