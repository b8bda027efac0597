"""Text formats of survey instruments: delimited text (CSV, TSV, space separated) and Leica GSI."""
