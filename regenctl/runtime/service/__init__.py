"""The vehicle daemon's service concerns around the control loop (:mod:`.daemon`): sd_notify
(:mod:`.notify`), the real-time setup (:mod:`.realtime`) and the status socket (:mod:`.status`).
"""
