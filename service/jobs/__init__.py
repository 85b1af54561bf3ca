"""Work done in the background: scheduled reports, housekeeping, and queued mode's job queue, its jobs and workers."""
