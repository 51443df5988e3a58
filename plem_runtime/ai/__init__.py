"""The AI server's logic: policies (:mod:`.policies`), the openpi protocol (:mod:`.openpi`),
the safety filter (:mod:`.safety_filter`), the streamer (:mod:`.streamer`) and the closed-loop
runner (:mod:`.runner`). The process is ``nodes/ai_server.py``.

May import: client, control, recordings, rt, bus, description and the core.
"""
