"""Numeric functions and C code generated from the symbolic models."""
from .generate import STRICT_CFLAGS, CodegenError, compile_shared, find_compiler, generate_c
from .numeric import BACKENDS, FastFunction, fast_sum, FunctionSet, cache_dir, compile_functions, compiled_library
from .registry import COVARIANCE_UPDATES, DEFAULT_MMAE_LEVELS, Entry, Registry, bayes_update, ekf_step_expressions

__all__ = [n for n in dir() if not n.startswith("_")]
