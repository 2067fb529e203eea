"""Small utilities shared by stages (progress reporting, seeding)."""
