"""`certify report` as a pipeline: its configuration, the stages in order, the document assembled
from them, and its rendering (markdown, HTML, figures); also the comparison's document."""
