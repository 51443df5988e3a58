"""Recordings: rosbag2 bags with MCAP storage (:mod:`.bag_files`: what ``plem record`` writes
and ``plem reindex`` recovers) and :func:`.recording.load_recording`, the one reader that
``plem plot``, ``plem play`` and the replay policy share.

May import: ros2, bus and the core (never zenoh: a recording is files).
"""
