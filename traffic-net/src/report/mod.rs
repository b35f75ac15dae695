//! The self-contained `report.html`: summary numbers, the calibration overlay, heat maps, plots and
//! a table of events, with every image inlined (base64) so the file can be mailed on its own.

/// Standard base64 (RFC 4648, with padding).
pub fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18u32, 12, 6, 0].iter().enumerate() {
            if i <= chunk.len() {
                out.push(ALPHABET[((n >> shift) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Escapes text for HTML element content and attribute values.
pub fn escape_html(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

enum Figure {
    Png { caption: String, png: Vec<u8> },
    Svg { caption: String, svg: String },
}

/// Builds `report.html`.
#[derive(Default)]
pub struct Report {
    title: String,
    summary: Vec<(String, String)>,
    notes: Vec<String>,
    figures: Vec<Figure>,
    table_header: Vec<String>,
    table_rows: Vec<Vec<String>>,
    table_total: usize,
}

/// Rows of the events table shown in the report; the rest are counted, the file has them all.
pub const MAX_TABLE_ROWS: usize = 500;

impl Report {
    /// A report titled `title`.
    pub fn new(title: &str) -> Self {
        Self {
            title: title.into(),
            ..Default::default()
        }
    }

    /// Adds a line to the summary table.
    pub fn summary(&mut self, key: &str, value: impl std::fmt::Display) -> &mut Self {
        self.summary.push((key.into(), value.to_string()));
        self
    }

    /// Adds a note (what was not computed and why, warnings).
    pub fn note(&mut self, text: &str) -> &mut Self {
        self.notes.push(text.into());
        self
    }

    /// Adds a PNG figure.
    pub fn png(&mut self, caption: &str, png: Vec<u8>) -> &mut Self {
        self.figures.push(Figure::Png {
            caption: caption.into(),
            png,
        });
        self
    }

    /// Adds an SVG figure (inlined as markup).
    pub fn svg(&mut self, caption: &str, svg: String) -> &mut Self {
        self.figures.push(Figure::Svg {
            caption: caption.into(),
            svg,
        });
        self
    }

    /// Sets the events table's column names.
    pub fn table_header(&mut self, header: &[&str]) -> &mut Self {
        self.table_header = header.iter().map(|s| s.to_string()).collect();
        self
    }

    /// Adds an events-table row (the first [`MAX_TABLE_ROWS`] are shown).
    pub fn table_row(&mut self, row: Vec<String>) -> &mut Self {
        self.table_total += 1;
        if self.table_rows.len() < MAX_TABLE_ROWS {
            self.table_rows.push(row);
        }
        self
    }

    /// The HTML document.
    pub fn render(&self) -> String {
        let mut h = String::new();
        let title = escape_html(&self.title);
        h.push_str(&format!(
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{title}</title>\n\
<style>body{{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}}\
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:0.9em}}\
th{{background:#eee}}figure{{display:inline-block;margin:1em;vertical-align:top}}\
figure img,figure svg{{max-width:560px;height:auto;border:1px solid #ddd}}.note{{color:#8a4b00}}</style>\n\
</head><body>\n<h1>{title}</h1>\n"
        ));
        if !self.summary.is_empty() {
            h.push_str("<h2>Summary</h2>\n<table>\n");
            for (k, v) in &self.summary {
                h.push_str(&format!(
                    "<tr><th>{}</th><td>{}</td></tr>\n",
                    escape_html(k),
                    escape_html(v)
                ));
            }
            h.push_str("</table>\n");
        }
        if !self.notes.is_empty() {
            h.push_str("<h2>Notes</h2>\n<ul>\n");
            for n in &self.notes {
                h.push_str(&format!("<li class=\"note\">{}</li>\n", escape_html(n)));
            }
            h.push_str("</ul>\n");
        }
        if !self.figures.is_empty() {
            h.push_str("<h2>Figures</h2>\n");
            for f in &self.figures {
                match f {
                    Figure::Png { caption, png } => h.push_str(&format!(
                        "<figure><img alt=\"{c}\" src=\"data:image/png;base64,{}\"><figcaption>{c}</figcaption></figure>\n",
                        base64(png),
                        c = escape_html(caption)
                    )),
                    Figure::Svg { caption, svg } => {
                        // Drop an XML declaration: it is not allowed inside HTML.
                        let body = match svg.find("<svg") {
                            Some(i) => &svg[i..],
                            None => svg.as_str(),
                        };
                        h.push_str(&format!(
                            "<figure>{body}<figcaption>{}</figcaption></figure>\n",
                            escape_html(caption)
                        ));
                    }
                }
            }
        }
        h.push_str("<h2>Events</h2>\n");
        if self.table_total == 0 {
            h.push_str("<p>No events.</p>\n");
        } else {
            if self.table_total > self.table_rows.len() {
                h.push_str(&format!(
                    "<p>First {} of {} events (all are in events.jsonl).</p>\n",
                    self.table_rows.len(),
                    self.table_total
                ));
            }
            h.push_str("<table>\n<tr>");
            for c in &self.table_header {
                h.push_str(&format!("<th>{}</th>", escape_html(c)));
            }
            h.push_str("</tr>\n");
            for row in &self.table_rows {
                h.push_str("<tr>");
                for c in row {
                    h.push_str(&format!("<td>{}</td>", escape_html(c)));
                }
                h.push_str("</tr>\n");
            }
            h.push_str("</table>\n");
        }
        h.push_str("</body></html>\n");
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (raw, enc) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(raw.as_bytes()), enc);
        }
    }

    #[test]
    fn report_escapes_and_inlines() {
        let mut r = Report::new("Run <1>");
        r.summary("frames", 10)
            .png("heat", vec![1, 2, 3])
            .svg("plot", "<?xml version=\"1.0\"?><svg></svg>".into())
            .table_header(&["a"])
            .table_row(vec!["x&y".into()]);
        let html = r.render();
        assert!(html.contains("<title>Run &lt;1&gt;</title>"));
        assert!(html.contains("data:image/png;base64,AQID"));
        assert!(html.contains("<figure><svg></svg>"));
        assert!(html.contains("<td>x&amp;y</td>"));
        assert!(!html.contains("<?xml"));
    }
}
