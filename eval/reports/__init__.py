"""The reports: the results files under docs/results (`results_files`), the tables drawn
from them (`report_tables`), and the generated blocks of the docs (`report`). It may use
the loop room."""
