"""Helpers shared by the tests: layouts, fake kinds, board links and daemons."""
