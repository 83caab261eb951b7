"""The reader log formats ``import_logs`` reads, apart from the importers themselves, so that the
command line can offer them without loading the importers."""

#: ``sllurp`` (LLRP tag reports), ``octane-csv`` (Impinj Octane / ItemTest), ``csv`` (any, with a
#: column mapping).
READER_FORMATS = ("sllurp", "octane-csv", "csv")
