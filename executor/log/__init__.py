"""The flight log (MCAP): incremental writer and reader."""
