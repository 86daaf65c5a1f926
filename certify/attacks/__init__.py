"""The threat catalogue (`threats`: every attack by name, its budget and what counts within it)
and the searched GNSS attacks (`gnss_search`)."""
