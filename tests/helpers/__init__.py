"""Test helpers shared by several test modules (fixture writers); not tests themselves."""
