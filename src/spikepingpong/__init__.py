"""SpikePingpong."""
