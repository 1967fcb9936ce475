"""Physics shared by the simulator and the processing (thesis chapter 4, section 5.1)."""
