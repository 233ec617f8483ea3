"""``auv-servo tune``: robust gains over the plant's uncertainty (:mod:`.search`)."""
