"""
The PlotJuggler layout (issue 14, item 6): valid XML, and every topic it names is in the contract.

Parsed with xml.etree; the topics are those the subscriber plugin selects and the topic part of
every curve name (a curve is ``<topic>/<field>``). A topic counts as in the contract when
docs/interfaces.md names it in backticks (relative names, so ``/monitor/cd_2sigma`` is
``monitor/cd_2sigma`` there; ``/diagnostics`` is absolute).
"""

from pathlib import Path
import re
import xml.etree.ElementTree as ElementTree

ROOT = Path(__file__).resolve().parent.parent
LAYOUT = ROOT / 'config' / 'plotjuggler' / 'cd_control_layout.xml'


def contract_topics() -> set:
    """Return every backticked name of docs/interfaces.md, with and without a leading '/'."""
    names = set(re.findall(r'`([^`\s]+)`', (ROOT / 'docs' / 'interfaces.md').read_text()))
    return names | {'/' + n.lstrip('/') for n in names}


def test_layout_is_xml_and_names_only_contract_topics():
    """Every selected topic and every curve's topic is a contract topic; each curve selected."""
    tree = ElementTree.parse(LAYOUT)
    selected = [t.get('name') for t in tree.iter('topic')]
    curves = [c.get('name') for c in tree.iter('curve')]
    assert len(selected) >= 12 and len(curves) >= 12
    known = contract_topics()
    missing = sorted(t for t in selected if t not in known)
    assert not missing, f'topics not in docs/interfaces.md: {missing}'
    for curve in curves:
        topic = next((t for t in sorted(selected, key=len, reverse=True)
                      if curve.startswith(t + '/')), None)
        assert topic is not None, f'curve {curve} plots a topic the layout does not subscribe'
    for name in ('/profile_2sigma', '/monitor/cd_2sigma', '/monitor/cusum', '/diagnostics'):
        assert name in selected
