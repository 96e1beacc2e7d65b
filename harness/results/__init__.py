"""Results: finished runs read back from the store, the leaderboard and the report."""
