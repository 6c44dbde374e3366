"""Gaps, duplicates and reordering in a source's batch numbers, within source epochs."""

from __future__ import annotations

# a number this far from the last one is no gap or late batch of the same run: a new epoch
EPOCH_JUMP = 100_000  # batches (1000 s of 10 ms batches)
EPOCH_EVIDENCE = 3  # consecutive batches past a jump, numbered one after another, that begin an epoch
EPOCH_SPACING = 100  # batches accepted in an epoch before the next may begin (1 s of 10 ms batches)


class SequenceTracker:
    """Counts gaps, duplicates and reordering in the sequence numbers of one source.

    A number more than EPOCH_JUMP away from the last (ahead or behind) is a jump: a restarted
    source, or a forged or corrupted number. One such batch proves nothing, and is held out
    (``jumps``, ``held_out``); EPOCH_EVIDENCE consecutive batches past the jump, numbered one
    after another, begin a new epoch, so that a source that really restarted is followed, and
    at most one epoch begins every EPOCH_SPACING batches, so that a stream of jumps costs a
    bounded number of restarts. ``epochs`` counts them; ``new_epoch`` says the last accepted
    batch began one; ``jumped`` that the last batch began a run of jumps.
    A first batch numbered N counts the N before it as lost: nothing published goes uncounted.
    """

    def __init__(self):
        self.last: int | None = None
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        self.out_of_order = 0
        self.epochs = 0  # epochs begun after the first
        self.new_epoch = False
        self.jumps = 0  # runs of batches past a jump (each held out until it proves an epoch)
        self.held_out = 0  # batches past a jump not (yet) taken as an epoch's
        self.jumped = False
        self._candidate: int | None = None  # the last number past a jump
        self._agreeing = 0  # consecutive numbers past the jump so far
        self._in_epoch = 0  # batches accepted since the last epoch began
        self._seen_recent: set[int] = set()

    def starts_epoch(self, sequence: int) -> bool:
        """Whether a batch of this number would begin a new epoch (see the class)."""
        return self.last is not None and abs(sequence - self.last) > EPOCH_JUMP

    def accept(self, sequence: int) -> bool:
        """Record a batch's number; False for a duplicate or a late batch (drop it)."""
        self.new_epoch = self.jumped = False
        if self.starts_epoch(sequence):
            if not self._proves_epoch(sequence):
                self.held_out += 1
                return False
            self.epochs += 1
            self.new_epoch = True
            self.last = None
            self._in_epoch = 0
            self._seen_recent.clear()
        else:
            self._candidate = None
        if sequence in self._seen_recent:
            self.duplicates += 1
            return False
        if self.last is None and self.received == 0 and self.epochs == 0 and sequence > 0:
            # the first batch this receiver sees is not its source's first: those before it were
            # published before anyone took them (a late start), and are counted as lost
            self.lost += sequence
        if self.last is not None and sequence < self.last:
            self.out_of_order += 1
            self.lost = max(0, self.lost - 1)  # it was counted as lost when its successor came
            self._remember(sequence)
            return False
        if self.last is not None and sequence > self.last + 1:
            self.lost += sequence - self.last - 1
        self.last = sequence
        self.received += 1
        self._in_epoch += 1
        self._remember(sequence)
        return True

    def _proves_epoch(self, sequence: int) -> bool:
        """Whether a batch past a jump completes the evidence for a new epoch."""
        if self._candidate is not None and sequence == self._candidate + 1:
            self._agreeing += 1
        else:
            self.jumps += 1
            self.jumped = True
            self._agreeing = 1
        self._candidate = sequence
        if self._agreeing < EPOCH_EVIDENCE or self._in_epoch < EPOCH_SPACING:
            return False
        self._candidate = None
        return True

    def _remember(self, sequence: int) -> None:
        self._seen_recent.add(sequence)
        if len(self._seen_recent) > 4096:
            floor = (self.last or 0) - 2048
            self._seen_recent = {s for s in self._seen_recent if s >= floor}
