"""Records in: readers of every file format, safe file names, the content-addressed blob store."""
