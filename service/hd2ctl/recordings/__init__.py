"""Recordings: every run to an MCAP file (docs/recordings.md), in four parts, one job each:
the writer (:mod:`~hd2ctl.recordings.writer`, the control process's), the reader
(:mod:`~hd2ctl.recordings.reader`), the listing of a directory
(:mod:`~hd2ctl.recordings.listing`) and the CSV export (:mod:`~hd2ctl.recordings.csv_export`),
on the shared file format (:mod:`~hd2ctl.recordings.format`). The API process reads and lists;
it never imports the writer."""
