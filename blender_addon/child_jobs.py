"""Operators that run a pipeline verb as a child process: Capture and Build Actor.

The verbs need SciPy, scikit-learn and OpenCV, which Blender's own Python lacks, and they
run for minutes, so an operator starts ``python -m pipeline …`` with the pipeline's
interpreter and returns to the UI at once. :class:`PipelineJobOperator` follows the child's
lines from a timer (the last one in the status bar, ``done/total`` lines on the progress
bar); Esc stops the child and everything it started (``pipeline.core.ChildJob``), and the
operator ends only once they are gone, so the verb's temporary outputs are removed before
the user goes on. In background mode (``blender --background``) the operator waits.
"""

from __future__ import annotations

import bpy

from ._core import pipeline_module


def start_pipeline_job(command):
    """``command`` started as a :class:`pipeline.core.ChildJob` in the environment of
    :mod:`.child_process` (the pipeline beside this add-on, the extension's wheels)."""
    from . import child_process

    return pipeline_module("core").ChildJob(
        command, cwd=str(child_process.package_root()), env=child_process.environment(command[0])
    )


class PipelineJobOperator:
    """Mix-in of an operator whose ``execute`` ends with ``return self.run_job(context, cmd)``.

    The operator defines ``job_label`` (its name in messages) and ``job_finished(context,
    job)``, called with the ended :class:`ChildJob` unless the user stopped it, returning
    the operator's result; ``job_ended(context)``, if defined, is called in every case (to
    remove what the operator itself wrote for the job)."""

    job_label = "Job"
    _job = None
    _timer = None

    def run_job(self, context, command):
        try:
            job = start_pipeline_job(command)
        except (OSError, ValueError) as exc:  # no such interpreter, a bad argument
            self._end(context)
            self.report({"ERROR"}, f"Could not start the pipeline: {exc}")
            return {"CANCELLED"}
        if bpy.app.background or not context.window_manager.windows:
            job.wait()
            for line in job.lines:
                print(line)
            return self._result(context, job)
        self._job = job
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            if job.stopping_since is None:
                job.stop()
                context.workspace.status_text_set(f"{self.job_label}: stopping…")
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        new = job.poll()
        if job.fraction is not None:
            context.window_manager.progress_update(int(100 * job.fraction))
        if new and job.stopping_since is None:
            context.workspace.status_text_set(f"{self.job_label}: {new[-1][-120:]}")
        if job.returncode is None:
            return {"RUNNING_MODAL"}
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        context.workspace.status_text_set(None)
        return self._result(context, job)

    def _result(self, context, job):
        try:
            if job.stopping_since is not None:
                self.report({"WARNING"}, f"{self.job_label} cancelled")
                return {"CANCELLED"}
            return self.job_finished(context, job)
        finally:
            self._end(context)

    def _end(self, context):
        ended = getattr(self, "job_ended", None)
        if ended is not None:
            ended(context)
