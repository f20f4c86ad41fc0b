"""Fault-aware control allocation (Sec. XI): an OSQP quadratic program with merged limits."""
from .allocator import AllocationError, AllocationResult, AllocatorSettings, ControlAllocator
from .injection import InjectionError, InjectionSettings, NullSpaceInjection

__all__ = ["AllocationError", "AllocationResult", "AllocatorSettings", "ControlAllocator", "InjectionError",
           "InjectionSettings", "NullSpaceInjection"]
