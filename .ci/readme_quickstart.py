"""Print the README's quickstart: the first ```python block after the "## Quickstart" heading (at most 10 lines)."""

import re
import sys
from pathlib import Path

text = Path(sys.argv[1]).read_text()
if "\n## Quickstart" not in text:
    sys.exit(f"{sys.argv[1]}: no '## Quickstart' section")
section = text.split("\n## Quickstart", 1)[1]
block = re.search(r"```python\n(.*?)```", section, re.S)
if block is None:
    sys.exit("README.md: no ```python block under '## Quickstart'")
code = block.group(1)
if len(code.strip().splitlines()) > 10:
    sys.exit(f"README.md: the quickstart has {len(code.strip().splitlines())} lines; it should fit in 10")
print(code)
