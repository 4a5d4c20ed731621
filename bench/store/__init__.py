"""The run log (SQLite): runs, frames, events, claims and resumes."""
