"""The SDK's errors: each names what went wrong and what to do about it."""

from __future__ import annotations


class SdkError(RuntimeError):
    """The SDK could not serve (services, contract, executor)."""


class ContractError(SdkError):
    """The Python mirrors or the services disagree with the Rust wire contract."""


class ExecutorNotFoundError(SdkError, TimeoutError):
    """No executor answered within the connect timeout (no services, or no observation)."""


class ChunkPublisherTakenError(SdkError):
    """``{prefix}/chunk`` already has its one publisher (another policy commands the arm)."""


class CameraNotFoundError(SdkError, TimeoutError):
    """``{prefix}/image`` did not appear within the connect timeout (no camera)."""


class NoFrameError(SdkError):
    """No received frame may answer the observation (none came, or each fails the frame check)."""
