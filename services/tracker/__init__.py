"""Tracker service: events -> core tracker -> track updates, lifecycle events, patch requests."""
