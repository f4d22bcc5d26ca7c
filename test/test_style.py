"""The shape of the code that a linter would check: lines of at most 99 columns.

Columns are characters, not bytes (θ, τ and · are one column each).
"""

import os

HERE = os.path.dirname(os.path.abspath(__file__))
TREES = (os.path.join(os.path.dirname(HERE), 'tsic_ros'), HERE)
MAX_COLUMNS = 99


def long_lines(trees=TREES, limit=MAX_COLUMNS):
    """['path:line: N columns'] of every .py line under `trees` longer than `limit`."""
    found = []
    for tree in trees:
        for dirpath, _, files in os.walk(tree):
            for name in sorted(files):
                if not name.endswith('.py'):
                    continue
                path = os.path.join(dirpath, name)
                with open(path, encoding='utf-8') as f:
                    for number, line in enumerate(f, 1):
                        width = len(line.rstrip('\n'))
                        if width > limit:
                            found.append(f'{os.path.relpath(path)}:{number}: {width} columns')
    return found


def test_no_line_is_longer_than_99_columns():
    assert long_lines() == []


def test_the_check_counts_characters_not_bytes(tmp_path):
    (tmp_path / 'a.py').write_text('# ' + 'θ' * 97 + '\n' + 'x' * 100 + '\n', encoding='utf-8')
    found = long_lines((str(tmp_path),))
    assert len(found) == 1 and found[0].endswith('a.py:2: 100 columns')
