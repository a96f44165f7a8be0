"""Benchmarks: tables of seconds (and errors) per stage and preset."""
