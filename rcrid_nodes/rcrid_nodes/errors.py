"""Exception and warning classes shared by the whole project.

Every error the library raises on bad input is a :class:`RcridError`, which is a
``ValueError``, so callers that only know ``ValueError`` still catch it. The message always
names the problem and where it is (bag, topic, sample index, parameter, ...).
"""

from __future__ import annotations


class RcridError(ValueError):
    """Base class of every named error of the project."""


class ParameterError(RcridError):
    """A parameter (file, node parameter, command-line value) is unknown, mistyped or out of range."""


class TopicMapError(ParameterError):
    """A topic map file (``rcrid analyze --topic-map``) is malformed or does not fit the bag.

    Unknown or missing keys, a field path the message type does not have, a ``select``
    naming a joint the message does not carry, a channel count other than the plan's axes.
    """


class SampleTimeError(RcridError):
    """A sample time is not a number in [25 us, 100 ms], or not whole nanoseconds."""


class SampleTimeMismatchError(SampleTimeError):
    """Plan, controller, weights or models carry different sample times (both named)."""


class DimensionMismatchError(RcridError):
    """Plan, controller, weights or data have different numbers of axes (both named)."""


class CdrError(RcridError):
    """A serialized CDR message does not have the expected layout."""


class BagError(RcridError):
    """A bag cannot be written or read, or its content breaks the recording contract."""


class BagExistsError(BagError):
    """The output bag directory already holds a bag."""


class BagInputError(BagError):
    """Data handed to a bag writer is malformed (shapes, sample index, skip entries, ids).

    Raised by :func:`rcrid_nodes.bag.write_record` for a bad record or ``skip`` entry and by
    :func:`rcrid_nodes.mcap_blocks.write_mcap` for inconsistent message groups or ids.
    """


class MissingTopicError(BagError):
    """A topic required by the reader is not in the bag."""


class WrongMessageTypeError(BagError):
    """A topic in the bag carries a different message type than the contract says."""


class NonFiniteSampleError(BagError):
    """A sample value is NaN or infinite."""


class SampleIndexError(BagError):
    """The sample index of a topic has a gap, a duplicate or is out of order."""


class StampJitterError(SampleIndexError):
    """A time stamp is further from its sample instant ``t0 + k Ts`` than the tolerance allows.

    Raised by :func:`rcrid_nodes.foreign_bag.read_foreign_bag` for ``index: stamp`` or
    ``log_time`` (the message names the topic, the message, the stamp and the deviation).
    """


class UnsupportedBagError(BagError):
    """A bag's storage, serialization or format cannot be read (named, with what is read)."""


class IndexRangeMismatchError(BagError):
    """The sample topics of a bag do not cover the same range of sample indices."""


class TruncatedBagError(BagError):
    """The bag file ends before its summary: the recording was cut (e.g. SIGKILL).

    Attributes
    ----------
    recovered : int
        Number of complete messages that could be read before the cut.

    """

    def __init__(self, message: str, recovered: int = 0) -> None:
        super().__init__(message)
        self.recovered = recovered


class CorruptBagError(BagError):
    """A record of the bag fails its CRC, does not decompress or is malformed."""


class MetadataMismatchError(BagError):
    """``metadata.yaml`` disagrees with the MCAP file it describes."""


class ConflictingMetadataError(BagError):
    """A latched topic (plan, controller) carries two different messages in one bag.

    A bag holds one run: one plan and one controller. Identical re-publications are fine;
    a second, different message (a stray publisher) makes the recording ambiguous.
    """


class MetadataFileMismatchError(ConflictingMetadataError):
    """A ``--plan`` / ``--controller`` file differs from the plan or controller the bag carries."""


class PlanMismatchError(BagError):
    """The bag's plan does not describe its data (the recorded excitation is not the plan's)."""


class UnsettledSteadyStateError(PlanMismatchError):
    """The plan counts a transient as steady state: its first steady period is not periodic."""


class BagWarning(UserWarning):
    """A bag was read, but something about it is not as a complete recording would be."""


class MissingMetadataWarning(BagWarning):
    """The bag directory has no ``metadata.yaml``; the ``.mcap`` file was read directly."""


class TruncatedBagWarning(BagWarning):
    """A truncated bag was read up to its last complete chunk on request."""


class ControllerError(RcridError):
    """A controller description (file, JSON, mapping) is malformed, too large or cannot run.

    A ``ValueError`` (through :class:`RcridError`), as the bare ``ValueError`` raised before.
    """


class PlausibilityWarning(UserWarning):
    """A configured value is accepted but physically implausible for the rig.

    E.g. a 6.7 MN force or a 2.4 m position excitation; the message names the value and
    the threshold.

    The thresholds are :data:`rcrid_nodes.plan.PLAUSIBLE_FORCE_RMS_N` and
    :data:`rcrid_nodes.plan.PLAUSIBLE_POSITION_RMS_M` (``docs/errors.md``).
    """
