"""The instrument simulator: scenarios, motion, sensors (``sweepmap simulate``)."""
