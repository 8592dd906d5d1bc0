//! The subset of YAML and XML that calibration files use, read into one tree.
//!
//! OpenCV's `cv::FileStorage` YAML starts with `%YAML:1.0` (a directive no YAML 1.1+
//! parser accepts) and tags matrices `!!opencv-matrix`; ROS's camera_info and hand-eye
//! files are plain block YAML. All of them are block mappings of scalars, flow
//! sequences and flow mappings (which may span lines), now and then a block sequence.
//! OpenCV's XML holds the same keys as elements. Errors give the line.

/// A parsed value.
#[derive(Debug, Clone, PartialEq)]
pub enum Node {
    /// A scalar, quotes removed.
    Scalar(String),
    /// A sequence.
    Seq(Vec<Node>),
    /// A mapping in file order.
    Map(Vec<(String, Node)>),
}

impl Node {
    /// The value of `key` in a mapping.
    pub fn get(&self, key: &str) -> Option<&Node> {
        match self {
            Node::Map(m) => m.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    /// A scalar's text.
    pub fn text(&self) -> Option<&str> {
        match self {
            Node::Scalar(s) => Some(s),
            _ => None,
        }
    }
}

/// A line-numbered parse error.
#[derive(Debug, Clone, PartialEq)]
pub struct ParseError {
    /// 1-based line.
    pub line: usize,
    /// What is wrong.
    pub msg: String,
}

fn err<T>(line: usize, msg: impl Into<String>) -> Result<T, ParseError> {
    Err(ParseError { line, msg: msg.into() })
}

/// One logical YAML line: indentation, text (comments gone, flow values joined), the
/// 1-based line it starts on.
struct Line {
    indent: usize,
    text: String,
    no: usize,
}

/// Removes a `#` comment that is not inside quotes.
fn strip_comment(s: &str) -> &str {
    let (mut single, mut double) = (false, false);
    let mut prev_space = true;
    for (i, c) in s.char_indices() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '#' if !single && !double && prev_space => return &s[..i],
            _ => {}
        }
        prev_space = c.is_whitespace();
    }
    s
}

/// The bracket depth a text leaves open (outside quotes).
fn open_depth(s: &str) -> i64 {
    let (mut single, mut double, mut d) = (false, false, 0);
    for c in s.chars() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '[' | '{' if !single && !double => d += 1,
            ']' | '}' if !single && !double => d -= 1,
            _ => {}
        }
    }
    d
}

fn lines(src: &str) -> Result<Vec<Line>, ParseError> {
    let mut out: Vec<Line> = Vec::new();
    let mut pending: Option<(Line, i64)> = None;
    for (i, raw) in src.lines().enumerate() {
        let no = i + 1;
        if raw[..raw.len() - raw.trim_start().len()].contains('\t') {
            return err(no, "a tab in the indentation (YAML indents with spaces)");
        }
        let body = strip_comment(raw).trim_end();
        if let Some((mut line, depth)) = pending.take() {
            line.text.push(' ');
            line.text.push_str(body.trim());
            let depth = depth + open_depth(body);
            if depth > 0 {
                pending = Some((line, depth));
            } else {
                out.push(line);
            }
            continue;
        }
        let trimmed = body.trim_start();
        if trimmed.is_empty() || trimmed.starts_with('%') || trimmed == "---" || trimmed == "..." {
            continue;
        }
        let line = Line { indent: body.len() - trimmed.len(), text: trimmed.to_string(), no };
        let depth = open_depth(trimmed);
        if depth > 0 {
            pending = Some((line, depth));
        } else {
            out.push(line);
        }
    }
    if let Some((line, _)) = pending {
        return err(line.no, "an unclosed [ or {");
    }
    Ok(out)
}

/// Splits `key: value` at the first `: ` (or a final `:`) outside quotes and brackets.
fn split_key(s: &str) -> Option<(&str, &str)> {
    let (mut single, mut double, mut depth) = (false, false, 0i64);
    let b = s.as_bytes();
    for (i, c) in s.char_indices() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '[' | '{' if !single && !double => depth += 1,
            ']' | '}' if !single && !double => depth -= 1,
            ':' if !single && !double && depth == 0 && (i + 1 == b.len() || b[i + 1] == b' ') => {
                return Some((s[..i].trim(), s[i + 1..].trim()));
            }
            _ => {}
        }
    }
    None
}

fn unquote(s: &str) -> String {
    let s = s.trim();
    if s.len() >= 2 && ((s.starts_with('"') && s.ends_with('"')) || (s.starts_with('\'') && s.ends_with('\''))) {
        s[1..s.len() - 1].to_string()
    } else {
        s.to_string()
    }
}

/// A value's text without a leading `!!tag` or `!tag`.
fn untag(s: &str) -> &str {
    let s = s.trim();
    if s.starts_with('!') { s.split_once(' ').map_or("", |(_, rest)| rest.trim()) } else { s }
}

/// Parses a flow value: `[a, b]`, `{k: v, ...}` or a scalar.
fn flow(s: &str, no: usize) -> Result<Node, ParseError> {
    let mut chars: Vec<char> = s.chars().collect();
    chars.push('\0');
    let mut pos = 0;
    let v = flow_value(&chars, &mut pos, no)?;
    skip_ws(&chars, &mut pos);
    if chars[pos] != '\0' {
        return err(
            no,
            format!("unexpected text after a value: {:?}", chars[pos..chars.len() - 1].iter().collect::<String>()),
        );
    }
    Ok(v)
}

fn skip_ws(c: &[char], pos: &mut usize) {
    while c[*pos].is_whitespace() {
        *pos += 1;
    }
}

fn flow_value(c: &[char], pos: &mut usize, no: usize) -> Result<Node, ParseError> {
    skip_ws(c, pos);
    match c[*pos] {
        '[' => {
            *pos += 1;
            let mut items = Vec::new();
            loop {
                skip_ws(c, pos);
                if c[*pos] == ']' {
                    *pos += 1;
                    return Ok(Node::Seq(items));
                }
                items.push(flow_value(c, pos, no)?);
                skip_ws(c, pos);
                match c[*pos] {
                    ',' => *pos += 1,
                    ']' => {}
                    _ => return err(no, "expected , or ] in a [ ] list"),
                }
            }
        }
        '{' => {
            *pos += 1;
            let mut items = Vec::new();
            loop {
                skip_ws(c, pos);
                if c[*pos] == '}' {
                    *pos += 1;
                    return Ok(Node::Map(items));
                }
                let key = flow_scalar(c, pos, true);
                skip_ws(c, pos);
                if c[*pos] != ':' {
                    return err(no, format!("expected : after {key:?} in a {{ }} mapping"));
                }
                *pos += 1;
                items.push((key, flow_value(c, pos, no)?));
                skip_ws(c, pos);
                match c[*pos] {
                    ',' => *pos += 1,
                    '}' => {}
                    _ => return err(no, "expected , or } in a { } mapping"),
                }
            }
        }
        '\0' => err(no, "a value is missing"),
        _ => Ok(Node::Scalar(flow_scalar(c, pos, false))),
    }
}

/// A scalar up to `,`, a closing bracket (or `:` for a key), quotes honoured.
fn flow_scalar(c: &[char], pos: &mut usize, key: bool) -> String {
    skip_ws(c, pos);
    let start = *pos;
    if c[start] == '"' || c[start] == '\'' {
        let q = c[start];
        *pos += 1;
        while c[*pos] != q && c[*pos] != '\0' {
            *pos += 1;
        }
        let s: String = c[start + 1..*pos].iter().collect();
        if c[*pos] == q {
            *pos += 1;
        }
        return s;
    }
    while !(matches!(c[*pos], ',' | ']' | '}' | '\0') || key && c[*pos] == ':') {
        *pos += 1;
    }
    let s: String = c[start..*pos].iter().collect();
    untag(&s).trim().to_string()
}

/// Parses the YAML subset.
pub fn parse_yaml(src: &str) -> Result<Node, ParseError> {
    let ls = lines(src)?;
    if ls.is_empty() {
        return err(1, "no content");
    }
    let mut i = 0;
    let node = block(&ls, &mut i, ls[0].indent)?;
    if i < ls.len() {
        return err(ls[i].no, "indentation does not match any mapping above");
    }
    Ok(node)
}

/// A block mapping or sequence whose entries sit at `indent`.
fn block(ls: &[Line], i: &mut usize, indent: usize) -> Result<Node, ParseError> {
    if ls[*i].text.starts_with("- ") || ls[*i].text == "-" {
        let mut items = Vec::new();
        while *i < ls.len() && ls[*i].indent == indent && (ls[*i].text.starts_with("- ") || ls[*i].text == "-") {
            let l = &ls[*i];
            let rest = l.text[1..].trim();
            *i += 1;
            if rest.is_empty() {
                items.push(child(ls, i, indent)?);
            } else if split_key(rest).is_some() && !rest.starts_with(['[', '{']) {
                // `- key: value` starts a mapping whose further keys align with `key`.
                let inner = indent + 2;
                let mut sub = vec![Line { indent: inner, text: rest.to_string(), no: l.no }];
                while *i < ls.len() && ls[*i].indent >= inner {
                    sub.push(Line { indent: ls[*i].indent, text: ls[*i].text.clone(), no: ls[*i].no });
                    *i += 1;
                }
                let mut j = 0;
                items.push(block(&sub, &mut j, inner)?);
            } else {
                items.push(flow(untag(rest), l.no)?);
            }
        }
        return Ok(Node::Seq(items));
    }
    let mut map: Vec<(String, Node)> = Vec::new();
    while *i < ls.len() && ls[*i].indent == indent {
        let l = &ls[*i];
        let Some((key, value)) = split_key(&l.text) else {
            return err(l.no, format!("expected `key: value`, found {:?}", l.text));
        };
        let key = unquote(key);
        if map.iter().any(|(k, _)| *k == key) {
            return err(l.no, format!("{key} appears twice"));
        }
        *i += 1;
        let value = untag(value);
        let node = if value.is_empty() { child(ls, i, indent)? } else { flow(value, l.no)? };
        map.push((key, node));
    }
    if *i < ls.len() && ls[*i].indent > indent {
        return err(ls[*i].no, "indented deeper than the mapping it follows");
    }
    Ok(Node::Map(map))
}

/// The block under a key or `-` at `indent` (an empty scalar when none follows).
fn child(ls: &[Line], i: &mut usize, indent: usize) -> Result<Node, ParseError> {
    match ls.get(*i) {
        Some(next) if next.indent > indent => block(ls, i, next.indent),
        // A block sequence may sit at its key's own indentation.
        Some(next) if next.indent == indent && next.text.starts_with('-') => block(ls, i, indent),
        _ => Ok(Node::Scalar(String::new())),
    }
}

/// Parses the XML subset of `cv::FileStorage`: elements (attributes skipped), text,
/// comments and the declaration. An element with child elements is a mapping; one with
/// text only a scalar.
pub fn parse_xml(src: &str) -> Result<Node, ParseError> {
    let b = src.as_bytes();
    let mut pos = 0;
    let line_at = |p: usize| src[..p.min(src.len())].matches('\n').count() + 1;
    // Open elements: name, children, text, the line it opened on.
    type Open = (String, Vec<(String, Node)>, String, usize);
    let mut stack: Vec<Open> = vec![(String::new(), Vec::new(), String::new(), 0)];
    while pos < b.len() {
        if b[pos] != b'<' {
            let end = src[pos..].find('<').map_or(b.len(), |k| pos + k);
            stack.last_mut().expect("root").2.push_str(&src[pos..end]);
            pos = end;
            continue;
        }
        let rest = &src[pos..];
        let skip = |open: &str, close: &str| rest.starts_with(open).then(|| rest.find(close).map(|k| k + close.len()));
        if let Some(len) = skip("<?", "?>").or_else(|| skip("<!--", "-->")).or_else(|| skip("<!", ">")) {
            let Some(len) = len else { return err(line_at(pos), "an unclosed <? or <!") };
            pos += len;
            continue;
        }
        let Some(end) = rest.find('>') else { return err(line_at(pos), "an unclosed <") };
        let tag = &rest[1..end];
        let here = line_at(pos);
        pos += end + 1;
        if let Some(name) = tag.strip_prefix('/') {
            let (open, children, text, at) = stack.pop().expect("root");
            if stack.is_empty() || open != name.trim() {
                return err(here, format!("</{}> closes <{open}> (opened on line {at})", name.trim()));
            }
            let node = if children.is_empty() { Node::Scalar(text.trim().to_string()) } else { Node::Map(children) };
            stack.last_mut().expect("parent").1.push((open, node));
            continue;
        }
        let self_closing = tag.ends_with('/');
        let name = tag.trim_end_matches('/').split_whitespace().next().unwrap_or("").to_string();
        if name.is_empty() {
            return err(here, "an element without a name");
        }
        if self_closing {
            stack.last_mut().expect("parent").1.push((name, Node::Scalar(String::new())));
        } else {
            stack.push((name, Vec::new(), String::new(), here));
        }
    }
    if stack.len() > 1 {
        let (open, _, _, at) = stack.pop().expect("open");
        return err(at, format!("<{open}> is never closed"));
    }
    let (_, mut top, _, _) = stack.pop().expect("root");
    match (top.len(), top.pop()) {
        (1, Some((_, node))) => Ok(node),
        _ => err(1, "expected one root element (opencv_storage)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &str) -> Node {
        Node::Scalar(v.into())
    }

    #[test]
    fn opencv_yaml_with_its_directive_tags_and_a_list_over_lines() {
        let src = "%YAML:1.0\n---\nimage_width: 640\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 6.1e+02, 0., 3.2e+02, 0.,\n       6.1e+02, 2.4e+02, 0., 0., 1. ]\n# a comment\nname: \"a # b\"\n";
        let n = parse_yaml(src).unwrap();
        assert_eq!(n.get("image_width"), Some(&s("640")));
        let m = n.get("camera_matrix").unwrap();
        assert_eq!(m.get("rows"), Some(&s("3")));
        let Some(Node::Seq(data)) = m.get("data") else { panic!("{m:?}") };
        assert_eq!(data.len(), 9);
        assert_eq!(data[8], s("1."));
        assert_eq!(n.get("name"), Some(&s("a # b")));
    }

    #[test]
    fn flow_mappings_block_sequences_and_nesting() {
        let src = "transform:\n  translation: {x: 0.1, y: -0.2, z: 0.5}\n  rotation:\n    w: 1.0\nlist:\n- 1\n- 2\nitems:\n  - a: 1\n    b: 2\n";
        let n = parse_yaml(src).unwrap();
        assert_eq!(n.get("transform").and_then(|t| t.get("translation")).and_then(|t| t.get("y")), Some(&s("-0.2")));
        assert_eq!(n.get("transform").and_then(|t| t.get("rotation")).and_then(|t| t.get("w")), Some(&s("1.0")));
        assert_eq!(n.get("list"), Some(&Node::Seq(vec![s("1"), s("2")])));
        let Some(Node::Seq(items)) = n.get("items") else { panic!() };
        assert_eq!(items[0].get("b"), Some(&s("2")));
    }

    #[test]
    fn broken_yaml_names_the_line() {
        assert_eq!(parse_yaml("a: 1\nb: [1, 2\n").unwrap_err().line, 2);
        assert_eq!(parse_yaml("a: 1\njust text\n").unwrap_err().line, 2);
        assert_eq!(parse_yaml("a: 1\na: 2\n").unwrap_err().line, 2);
        assert_eq!(parse_yaml("a: {x 1}\n").unwrap_err().line, 1);
    }

    #[test]
    fn opencv_xml() {
        let src = "<?xml version=\"1.0\"?>\n<opencv_storage>\n<image_width>640</image_width>\n<!-- c -->\n<camera_matrix type_id=\"opencv-matrix\">\n  <rows>3</rows>\n  <cols>3</cols>\n  <dt>d</dt>\n  <data>\n    1. 0. 2. 0. 1. 3. 0. 0. 1.</data></camera_matrix>\n<empty/>\n</opencv_storage>\n";
        let n = parse_xml(src).unwrap();
        assert_eq!(n.get("image_width"), Some(&s("640")));
        assert_eq!(n.get("camera_matrix").and_then(|m| m.get("data")), Some(&s("1. 0. 2. 0. 1. 3. 0. 0. 1.")));
        assert_eq!(n.get("empty"), Some(&s("")));
        let e = parse_xml("<opencv_storage>\n<a>1</b>\n</opencv_storage>").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(parse_xml("<opencv_storage><a>1</a>").is_err());
    }
}
