"""The lookup service: the pose database and the database hypothesis per frame."""
