"""Benchmarks behind `savn bench ...`: each module runs one, prints a table and returns (and
writes) its results. Reference implementations they compare against are optional."""
