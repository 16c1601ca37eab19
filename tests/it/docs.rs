//! The documents that describe the engine agree with it: the file-format table in
//! docs/formats.md is the schema's own table, row for row.

use crate::common::repo;
use smartrefine::scene::schema::format_table;

#[test]
fn the_format_table_is_the_schema() {
    let text = std::fs::read_to_string(repo("docs/formats.md")).expect("docs/formats.md");
    let (begin, end) = ("<!-- schema:begin -->", "<!-- schema:end -->");
    let start = text.find(begin).expect("schema:begin marker") + begin.len();
    let stop = text.find(end).expect("schema:end marker");
    let rows = |t: &str| -> Vec<String> {
        t.lines()
            .map(str::trim)
            .filter(|l| l.starts_with('|'))
            .map(|l| l.split('|').map(str::trim).collect::<Vec<_>>().join("|"))
            .collect()
    };
    assert_eq!(
        rows(&text[start..stop]),
        rows(&format_table()),
        "docs/formats.md's table differs from the schema (smartrefine::scene::schema)"
    );
}
