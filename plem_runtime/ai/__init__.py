"""The AI server's parts: policies (:mod:`.policies`), the openpi protocol (:mod:`.openpi`),
the safety filter (:mod:`.safety_filter`), the streamer (:mod:`.streamer`) and the
closed-loop runner (:mod:`.runner`). The process is ``plem_runtime.nodes.ai_server``."""
