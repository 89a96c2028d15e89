"""A take refined in segments, in parallel processes: its frames cut into contiguous
segments, each refined by :func:`~pipeline.capture.refine_take.refine_sequence`, in a worker
process when there are several, and stitched back in order.

A segment's track starts from the estimates of the ``overlap`` frames before it (its
warm-up), refined with it and then dropped, so each frame comes from the segment it belongs
to and its track is already settled there. Where the segments fall depends on the take's
length alone, never on the number of workers, and each segment is refined the same way
wherever it runs: the take comes out the same from one worker as from several, on any
machine. (A track carried from one segment into the next would make every segment wait for
the one before.) The segments are balanced: an even number of them (one for a short take),
the first, without a warm-up, keeping ``overlap`` frames more, so that two workers have the
same number of frames to refine.

Where two neighbouring segments answer the shared frames differently (:data:`SEAM_DEG`: one
took a body facing the other way, say), each is refined again carrying the other's answer
into it (the later one from its warm-up, the earlier one backwards from its end), and the
pair of tracks that agree and fit their silhouettes best (the refiner's costs summed over
both segments' frames) is kept, the two as they were included. It is decided as soon as
both segments are refined, so a segment's silhouettes are kept no longer than until then.

The workers are forked (Linux), so the fitted refiner, the model and the cameras are
inherited, not sent; only a segment's estimates and silhouettes go through the pipe. Each
worker computes with one thread. They report each finished pass to the parent, which keeps
the one progress line. They ignore Ctrl-C and die with the parent: the parent ends them when
it stops for any reason (:meth:`ParallelRefinement.close`), and the kernel ends them when
the parent is killed outright (``PR_SET_PDEATHSIG``). One worker refines the segments in
this process, one after the other.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import queue
import signal
import threading
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ..core import PipelineError, die_with_parent, one_opencv_thread
from .refine_take import refine_sequence

OVERLAP = 8  # frames of warm-up before each segment but the first
# Two tracks that answer the frames they share (a segment's warm-up) this differently, in
# degrees between their poses (:func:`pose_disagreement`), took different branches: a body
# seen from behind fits its silhouettes about as well as one seen from the front, and a
# segment that starts afresh may take the other.
SEAM_DEG = 15.0
SIDES = ("later", "earlier")  # a seam's two re-refinements: each segment carried from the other
_POLL_SECONDS = 0.2

# What the workers inherit when they fork: set just before the pool starts, cleared after.
_SHARED: dict = {}


def machine_workers() -> int:
    """The cores this process may run on: the default number of workers."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def check_workers(workers) -> int:
    """``workers``, or the machine's cores when None; refused below 1."""
    if workers is None:
        return machine_workers()
    if int(workers) != workers or workers < 1:
        raise PipelineError(f"--workers must be 1 or more, got {workers}")
    return int(workers)


def segment_ends(total: int, longest: int, overlap: int = OVERLAP) -> list[int]:
    """The end frame (exclusive) of each segment of a take of ``total`` frames: an even
    number of segments, each refining at most about ``longest`` frames (warm-up included),
    all refining the same number of frames, none keeping fewer than ``overlap`` frames
    (fewer segments then, down to one)."""
    if total <= 0:
        return []
    count = 2 * max(1, math.ceil(total / (2 * max(longest, 2 * overlap + 1))))
    while count > 1:
        work = math.ceil((total + (count - 1) * overlap) / count)
        if work - overlap >= max(overlap, 1):
            break
        count -= 1
    if count == 1:
        return [total]
    work = math.ceil((total + (count - 1) * overlap) / count)
    ends = [work]
    while ends[-1] < total:
        ends.append(min(total, ends[-1] + work - overlap))
    return ends


class _PassReport:
    """The ``progress`` a worker's :func:`refine_sequence` calls after each pass."""

    def __init__(self, reports, segment: int):
        self.reports, self.segment = reports, segment

    def update(self, n: int = 1) -> None:
        self.reports.put((self.segment, os.getpid()))


def _worker_start(reports) -> None:
    # the parent alone answers Ctrl-C and SIGTERM (inherited handlers would print a
    # traceback per worker); it ends the workers itself, and the kernel does if it is killed
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    die_with_parent(_SHARED.get("parent"))
    if threading.get_ident() != _SHARED.get("forker"):
        # The pool forked this worker from its own thread in place of one that died, while
        # the parent reports that and ends the pool. It must not take a task: waiting for
        # one holds the pool's queue lock, and the kernel ends this process holding it when
        # the pool's thread ends (PR_SET_PDEATHSIG follows the forking thread), which would
        # leave the parent's terminate waiting for the lock for ever.
        while True:
            signal.pause()
    _SHARED["reports"] = reports


def _refine_segment(task):
    segment, rotations, world, windows, starts = task
    shared = _SHARED
    shared["reports"].put((segment, os.getpid()))  # begun, by this process
    with threadpool_limits(1):
        rotations, world, infos = refine_sequence(
            shared["refiner"],
            shared["model"],
            rotations,
            world,
            shared["cameras"],
            windows,
            shared["passes"],
            progress=_PassReport(shared["reports"], segment),
            start_rotations=starts,
        )
    return segment, rotations, world, np.array([i["cost_after"] for i in infos], dtype=float)


def _reversed_task(task):
    """``task`` with its frames in the other order: refined from its end, its first pass
    runs backwards."""
    segment, rotations, world, windows, starts = task
    return segment, rotations[::-1], world[::-1], list(windows[::-1]), None if starts is None else starts[::-1]


def pose_disagreement(a, b) -> float:
    """Degrees between two tracks' answers (F, B, 3, 3) to the same frames, the root first
    as in a model's bones: per frame the root's angle or the bones' mean angle, whichever is
    larger (a body facing the other way may differ in its root alone), the median over the
    frames."""
    cos = (np.einsum("fbij,fbij->fb", a, b) - 1.0) / 2.0
    angles = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return float(np.median(np.maximum(angles[:, 0], angles.mean(axis=1))))


@dataclass
class _Track:
    """One segment: its task (kept while a seam may need it refined again), its first
    refined frame (warm-up included) and first kept frame, and once refined, its rotations,
    world roots and the refiner's costs from its first refined frame on."""

    task: tuple | None
    begin: int
    start: int
    rotations: np.ndarray | None = None
    world: np.ndarray | None = None
    costs: np.ndarray | None = None

    @property
    def kept(self) -> slice:
        """Its own frames among the refined ones."""
        return slice(self.start - self.begin, None)


class ParallelRefinement:
    """Frames of a take given batch by batch (:meth:`add`) and refined in ``workers``
    processes while more frames come; :meth:`finish` waits for them and returns the whole
    take refined. ``total``: the take's frame count, when known, to balance the segments
    (:func:`segment_ends`); otherwise a segment is cut every ``longest`` frames. ``progress``
    (a :class:`~pipeline.core.Progress`) is advanced by the refined frames, or by the
    refined frames times the passes with ``per_pass``. Use it as a context manager: leaving
    it ends every worker."""

    def __init__(
        self,
        refiner,
        model,
        cameras,
        passes: int,
        workers: int,
        total: int | None = None,
        longest: int = 128,
        overlap: int = OVERLAP,
        progress=None,
        per_pass: bool = False,
    ):
        if passes < 1:
            raise PipelineError(f"refinement passes must be 1 or more, got {passes}")
        self.passes, self.overlap, self.longest = passes, overlap, longest
        self.progress, self.per_pass = progress, per_pass
        self.ends = segment_ends(total, longest, overlap) if total else None
        self.workers = workers
        self.rotations, self.world, self.starts = [], [], []
        self.windows = {}  # frame index → its row of silhouettes, while a segment may still need it
        self.cut = 0  # where the next segment starts
        self.pending = {}  # segment → its async result
        self.tracks = {}  # segment → its _Track
        self.seam = 0  # the next seam to settle: between this segment and the next
        self.seam_jobs = {}  # seam → [the two re-refinements' async results]
        self.seams = []  # each seam whose tracks disagreed: where, by how much, which pair was kept
        self.passes_done, self.credited, self.kept, self.worker = {}, {}, {}, {}  # per segment
        self.segments = 0
        _SHARED.clear()
        _SHARED.update(refiner=refiner, model=model, cameras=list(cameras), passes=passes, parent=os.getpid())
        if workers == 1:
            self.reports, self.pool = queue.SimpleQueue(), None
            _SHARED["reports"] = _Reports(self._report)  # the progress line moves pass by pass
        else:
            context = multiprocessing.get_context("fork")
            self.reports = context.Queue()
            _SHARED["forker"] = threading.get_ident()
            # The workers fill the cores, so OpenCV's threads within one would only contend.
            # They are stopped here, before the fork: a child cannot stop them (a pool its
            # parent had used waits on threads the child does not have, for ever).
            with one_opencv_thread():
                self.pool = context.Pool(workers, initializer=_worker_start, initargs=(self.reports,))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self) -> None:
        """End every worker now (their unfinished segments are dropped) and wait for them."""
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None
        _SHARED.clear()

    def __len__(self):
        return len(self.rotations)

    def add(self, rotations, world, windows, starts=None) -> None:
        """Estimated frames (N, B, 3, 3) local rotations and (N, 3) world roots, their
        silhouettes ``windows[f][c]`` (None where missing) and extra starts (N, K, B, 3, 3),
        following the frames given before."""
        first = len(self.rotations)
        self.rotations.extend(np.asarray(rotations, dtype=float))
        self.world.extend(np.asarray(world, dtype=float).reshape(-1, 3))
        self.starts.extend([None] * len(rotations) if starts is None else list(starts))
        for i, row in enumerate(windows):
            self.windows[first + i] = row
        while True:
            end = self._next_end()
            if end > len(self.rotations):
                break
            self._submit(end)
        self._drain(block=len(self.pending) > 2 * self.workers)

    def finish(self) -> tuple[np.ndarray, np.ndarray]:
        """Every frame given, refined: (N, B, 3, 3) rotations and (N, 3) world roots."""
        while self.cut < len(self.rotations):
            self._submit(min(self._next_end(), len(self.rotations)))
        while self.pending or self.seam_jobs or self.seam < self.segments - 1:
            self._drain(block=True)
        rotations = np.array(self.rotations, dtype=float)
        world = np.array(self.world, dtype=float).reshape(-1, 3)
        for track in self.tracks.values():
            rot, wor = track.rotations[track.kept], track.world[track.kept]
            rotations[track.start : track.start + len(rot)] = rot
            world[track.start : track.start + len(rot)] = wor
        return rotations, world

    def _next_end(self) -> int:
        later = [e for e in self.ends or () if e > self.cut]
        return later[0] if later else self.cut + self.longest

    def _submit(self, end: int) -> None:
        start = self.cut
        begin = max(0, start - self.overlap)
        frames = range(begin, end)
        starts = None
        if any(self.starts[f] is not None for f in frames):
            starts = np.array([self.starts[f] for f in frames])
        task = (
            self.segments,
            np.array([self.rotations[f] for f in frames]),
            np.array([self.world[f] for f in frames]),
            [self.windows[f] for f in frames],
            starts,
        )
        self.passes_done[self.segments] = self.credited[self.segments] = 0
        self.kept[self.segments] = end - start
        if self.pool is None:
            result = _Refined(_refine_segment(task))
        else:
            result = self.pool.apply_async(_refine_segment, (task,))
        self.pending[self.segments] = result
        self.tracks[self.segments] = _Track(task, begin, start)
        self.segments += 1
        self.cut = end
        for f in range(begin, max(begin, end - self.overlap)):
            self.windows.pop(f, None)

    def _drain(self, block: bool) -> None:
        """Take in the workers' reports and finished segments; with ``block``, until at
        least one segment has finished."""
        while True:
            while not self.reports.empty():
                self._report(*self.reports.get())
            finished = [s for s, result in self.pending.items() if result.ready()]
            for segment in finished:
                track = self.tracks[segment]
                # a worker's error is raised here
                _, track.rotations, track.world, track.costs = self.pending.pop(segment).get()
                self._credit(segment, finished=True)
            settled = self._settle_seams()
            if finished or settled or not block or not (self.pending or self.seam_jobs):
                return
            try:
                # waiting on the reports wakes as soon as a pass ends
                self._report(*self.reports.get(timeout=_POLL_SECONDS))
            except queue.Empty:
                self._check_workers()

    def _settle_seams(self) -> bool:
        """Settle the seams whose two segments are refined, in order (see the module's
        docstring); whether one was settled."""
        settled = False
        while self.seam + 1 < self.segments:
            k = self.seam
            first, second = self.tracks[k], self.tracks[k + 1]
            if first.rotations is None or second.rotations is None:
                return settled
            if k not in self.seam_jobs:
                shared = self._shared(k)
                warm = second.rotations[: second.start - second.begin]
                apart = pose_disagreement(first.rotations[shared], warm) if len(warm) else 0.0
                if apart <= SEAM_DEG:
                    self._seam_done(k)
                    settled = True
                    continue
                self.seams.append({"frame": int(second.start), "disagreement_deg": round(apart, 1)})
                self.seam_jobs[k] = self._carry_across(k)
            jobs = self.seam_jobs[k]
            if not all(job.ready() for job in jobs):
                return settled
            self._choose_across(k, [job.get() for job in jobs])
            del self.seam_jobs[k]
            self._seam_done(k)
            settled = True
        return settled

    def _shared(self, k: int) -> slice:
        """Where segment ``k + 1``'s warm-up lies among segment ``k``'s refined frames."""
        first, second = self.tracks[k], self.tracks[k + 1]
        return slice(second.begin - first.begin, second.start - first.begin)

    def _carry_across(self, k: int) -> list:
        """Refine segment ``k + 1`` again from segment ``k``'s answers to their shared frames,
        and segment ``k`` backwards from segment ``k + 1``'s."""
        first, second = self.tracks[k], self.tracks[k + 1]
        shared, warm = self._shared(k), slice(0, second.start - second.begin)
        later, earlier = list(second.task), list(first.task)
        for task in (later, earlier):
            task[1], task[2] = task[1].copy(), task[2].copy()
        later[1][warm], later[2][warm] = first.rotations[shared], first.world[shared]
        earlier[1][shared], earlier[2][shared] = second.rotations[warm], second.world[warm]
        jobs = []
        for side, task in zip(SIDES, (later, _reversed_task(earlier))):
            task = (("seam", k, side), *task[1:])
            if self.pool is None:
                jobs.append(_Refined(_refine_segment(task)))
            else:
                jobs.append(self.pool.apply_async(_refine_segment, (task,)))
        return jobs

    def _choose_across(self, k: int, results) -> None:
        """Keep, of segments ``k`` and ``k + 1`` as they were and each carried from the
        other, the pair whose summed costs over their kept frames are least."""
        first, second = self.tracks[k], self.tracks[k + 1]
        (_, *later), (_, *back) = results
        back = [a[::-1] for a in back]

        def total(first_costs, second_costs):
            return float(np.nansum(first_costs[first.kept]) + np.nansum(second_costs[second.kept]))

        choices = [
            (total(first.costs, second.costs), None),
            (total(first.costs, later[2]), "later"),
            (total(back[2], second.costs), "earlier"),
        ]
        best = min(choices, key=lambda c: c[0])[1]
        self.seams[-1].update(
            kept=best or "both as refined", costs={n or "both as refined": round(c, 3) for c, n in choices}
        )
        if best == "later":
            second.rotations, second.world, second.costs = later
        elif best == "earlier":
            first.rotations, first.world, first.costs = back

    def _seam_done(self, k: int) -> None:
        # segment k's seams are both settled now: its silhouettes are needed no more
        self.tracks[k].task = None
        self.seam = k + 1

    def _report(self, segment, pid: int) -> None:
        """A worker's report: ``segment`` begun by process ``pid``, or a pass of it done."""
        if not isinstance(segment, int):
            self.worker.setdefault(segment, pid)  # a seam's re-refinement: not on the progress line
            return
        if segment not in self.worker:
            self.worker[segment] = pid
        else:
            self._credit(segment)

    def _check_workers(self) -> None:
        """Raise if a segment's worker died before finishing it (a pool would wait forever)."""
        jobs = list(self.pending.items())
        jobs += [(("seam", k, side), job) for k, pair in self.seam_jobs.items() for side, job in zip(SIDES, pair)]
        for segment, result in jobs:
            pid = self.worker.get(segment)
            if pid is None or result.ready() or _running(pid):
                continue
            if not result.wait(1.0):
                raise PipelineError(
                    f"a refinement worker (process {pid}) ended without finishing its frames "
                    "(killed, or out of memory?); try again with fewer --workers"
                )

    def _credit(self, segment: int, finished: bool = False) -> None:
        """Count a pass of ``segment`` (all of them when ``finished``) on the progress line."""
        done = self.passes if finished else min(self.passes, self.passes_done[segment] + 1)
        self.passes_done[segment] = done
        kept = self.kept[segment]
        units = kept * done if self.per_pass else kept * done // self.passes
        if self.progress is not None and units > self.credited[segment]:
            self.progress.update(units - self.credited[segment])
        self.credited[segment] = max(units, self.credited[segment])


class _Reports:
    """The reports of segments refined in this process, taken as they come."""

    def __init__(self, take):
        self.put = lambda report: take(*report)


class _Refined:
    """A segment refined in this process, answering as the pool's pending results do."""

    def __init__(self, value):
        self.value = value

    def ready(self) -> bool:
        return True

    def wait(self, timeout=None) -> bool:
        return True

    def get(self):
        return self.value


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def refine_in_parallel(
    refiner,
    model,
    rotations,
    world,
    cameras,
    masks_rows,
    passes: int,
    workers: int,
    progress=None,
    start_rotations=None,
    longest: int = 128,
    overlap: int = OVERLAP,
):
    """:func:`refine_sequence` of a whole take (arguments as there; ``progress`` counts
    frames times passes) in ``workers`` processes; returns the refined rotations and world
    roots."""
    n = len(rotations)
    with ParallelRefinement(
        refiner, model, cameras, passes, workers, n, longest, overlap, progress, per_pass=True
    ) as parallel:
        for first in range(0, n, longest):
            rows = range(first, min(n, first + longest))
            parallel.add(
                np.asarray(rotations)[first : rows.stop],
                np.asarray(world)[first : rows.stop],
                [masks_rows[f] for f in rows],
                None if start_rotations is None else np.asarray(start_rotations)[first : rows.stop],
            )
        return parallel.finish()
