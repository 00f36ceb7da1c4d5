"""Shared service plumbing: zenoh transport, logging, signals, liveliness/status, flow control."""
