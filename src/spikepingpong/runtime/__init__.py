"""Runtime: run folders and the main job."""
