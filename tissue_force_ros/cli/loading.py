# Copyright 2026 tissue_force_ros maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Loading the insertions of bags for ``identify`` and ``diagnose``: bad samples left out."""


def load_clean_trials(bags, recover, topics=None, what='identify'):
    """
    Return the insertions of ``bags``, bad samples left out (a note each) and damage handled.

    Bags with non-finite, implausible or out-of-order samples (or read with ``recover``) are
    analysed from a temporary copy without them; the trials keep the original bag names.
    """
    import shutil
    import tempfile
    from ..bag.errors import BagError
    from ..bag.samples import prepare_bags
    from ..bag.trials import load_trials
    from .inputs import warn
    work = tempfile.mkdtemp(prefix=f'tissue-force-{what}-')
    try:
        paths, _ = prepare_bags(bags, work, recover=recover, note=warn)
        names = dict(zip(paths, [str(b) for b in bags]))
        try:
            trials = load_trials(paths, topics=topics)
        except BagError as exc:       # name the user's bag, not the temporary copy
            raise BagError(exc.reason, names.get(exc.path, exc.path), exc.topic,
                           exc.offset) from None
        for tr in trials:
            tr.bag = names.get(tr.bag, tr.bag)
        return trials
    finally:
        shutil.rmtree(work, ignore_errors=True)


__all__ = ['load_clean_trials']
