#include "pp/config/config.hpp"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/io/tokenizer.h>
#include <google/protobuf/text_format.h>

#include <algorithm>
#include <charconv>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "pp/config/options.pb.h"
#include "pp/util/args.hpp"

namespace pp::config {

namespace gp = google::protobuf;
namespace fs = std::filesystem;

namespace {

void collect_names(const gp::Descriptor* d, std::set<const gp::Descriptor*>& seen, std::vector<std::string>& fields,
                   std::vector<std::string>& enum_values) {
  if (!seen.insert(d).second) return;
  for (int i = 0; i < d->field_count(); ++i) {
    const gp::FieldDescriptor* f = d->field(i);
    fields.push_back(f->name());
    if (f->enum_type() != nullptr) {
      for (int k = 0; k < f->enum_type()->value_count(); ++k) enum_values.push_back(f->enum_type()->value(k)->name());
    }
    if (f->message_type() != nullptr) collect_names(f->message_type(), seen, fields, enum_values);
  }
}

// The name protobuf quotes after `prefix` in `message` (an identifier), or
// false. A plain scan: std::regex recursed once per character and overflowed
// the stack on a 25k-character unknown name.
bool quoted_after(const std::string& message, const char* prefix, std::string* word) {
  const size_t at = message.find(prefix);
  if (at == std::string::npos) return false;
  const size_t begin = at + std::char_traits<char>::length(prefix);
  const size_t end = message.find('"', begin);
  if (end == std::string::npos || end == begin) return false;
  *word = message.substr(begin, end - begin);
  return true;
}

// Names longer than any field get no suggestion (and no quadratic edit distance).
constexpr size_t kMaxSuggestedNameLength = 128;

std::string closest(const std::string& word, const std::vector<std::string>& candidates) {
  std::string best;
  if (word.size() > kMaxSuggestedNameLength) return best;
  size_t best_d = std::max<size_t>(3, word.size() / 3) + 1;
  for (const auto& c : candidates) {
    size_t d = edit_distance(word, c);
    if (d < best_d) {
      best_d = d;
      best = c;
    }
  }
  return best;
}

class Collector : public gp::io::ErrorCollector {
 public:
  Collector(std::string origin, const gp::Descriptor* root) : origin_(std::move(origin)) {
    std::set<const gp::Descriptor*> seen;
    collect_names(root, seen, fields_, enum_values_);
  }
  void AddError(int line, int column, const std::string& message) override { add("error", line, column, message); }
  void AddWarning(int line, int column, const std::string& message) override { add("warning", line, column, message); }
  const std::string& text() const { return text_; }
  bool has_errors() const { return errors_ > 0; }

 private:
  void add(const char* kind, int line, int column, const std::string& message) {
    if (kind[0] == 'e') ++errors_;
    std::string hint;
    std::string word;
    if (quoted_after(message, "has no field named \"", &word)) {
      std::string c = closest(word, fields_);
      if (!c.empty()) hint = " (did you mean '" + c + "'?)";
    } else if (quoted_after(message, "Unknown enumeration value of \"", &word)) {
      std::string c = closest(word, enum_values_);
      if (!c.empty()) hint = " (did you mean '" + c + "'?)";
    }
    text_ += origin_ + ":" + std::to_string(line + 1) + ":" + std::to_string(column + 1) + ": " + kind + ": " +
             message + hint + "\n";
  }
  std::string origin_;
  std::vector<std::string> fields_, enum_values_;
  std::string text_;
  int errors_ = 0;
};

std::string read_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw ConfigError(path + ": cannot open config file");
  std::ostringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

double numeric_value(const gp::Message& msg, const gp::FieldDescriptor* f, int index) {
  const gp::Reflection* r = msg.GetReflection();
  const bool rep = f->is_repeated();
  switch (f->cpp_type()) {
    case gp::FieldDescriptor::CPPTYPE_INT32: return rep ? r->GetRepeatedInt32(msg, f, index) : r->GetInt32(msg, f);
    case gp::FieldDescriptor::CPPTYPE_INT64:
      return static_cast<double>(rep ? r->GetRepeatedInt64(msg, f, index) : r->GetInt64(msg, f));
    case gp::FieldDescriptor::CPPTYPE_UINT32: return rep ? r->GetRepeatedUInt32(msg, f, index) : r->GetUInt32(msg, f);
    case gp::FieldDescriptor::CPPTYPE_UINT64:
      return static_cast<double>(rep ? r->GetRepeatedUInt64(msg, f, index) : r->GetUInt64(msg, f));
    case gp::FieldDescriptor::CPPTYPE_DOUBLE: return rep ? r->GetRepeatedDouble(msg, f, index) : r->GetDouble(msg, f);
    case gp::FieldDescriptor::CPPTYPE_FLOAT: return rep ? r->GetRepeatedFloat(msg, f, index) : r->GetFloat(msg, f);
    default: return 0.0;
  }
}

std::string number_text(double v) {
  std::ostringstream os;
  os << v;
  return os.str();
}

bool is_numeric(const gp::FieldDescriptor* f) {
  switch (f->cpp_type()) {
    case gp::FieldDescriptor::CPPTYPE_INT32:
    case gp::FieldDescriptor::CPPTYPE_INT64:
    case gp::FieldDescriptor::CPPTYPE_UINT32:
    case gp::FieldDescriptor::CPPTYPE_UINT64:
    case gp::FieldDescriptor::CPPTYPE_DOUBLE:
    case gp::FieldDescriptor::CPPTYPE_FLOAT: return true;
    default: return false;
  }
}

// `v` relative to `base_dir` (when relative), made canonical; false when it
// does not exist (`*out` is then the path that was looked for).
bool resolve_path(const std::string& v, const std::string& base_dir, std::string* out) {
  fs::path p(v);
  if (p.is_relative() && !base_dir.empty()) p = fs::path(base_dir) / p;
  std::error_code ec;
  if (!fs::exists(p, ec)) {
    *out = p.string();
    return false;
  }
  fs::path canonical = fs::weakly_canonical(p, ec);
  *out = ec ? p.string() : canonical.string();
  return true;
}

void validate_message(gp::Message& msg, const std::string& prefix, const std::string& base_dir,
                      std::vector<std::string>& errors) {
  const gp::Descriptor* d = msg.GetDescriptor();
  const gp::Reflection* r = msg.GetReflection();
  for (int i = 0; i < d->field_count(); ++i) {
    const gp::FieldDescriptor* f = d->field(i);
    const std::string name = prefix.empty() ? f->name() : prefix + "." + f->name();
    const FieldRule& rule = f->options().GetExtension(pp::config::rule);
    const bool has_rule = f->options().HasExtension(pp::config::rule);

    if (f->is_repeated()) {
      const int n = r->FieldSize(msg, f);
      if (has_rule && rule.has_min_count() && static_cast<uint32_t>(n) < rule.min_count()) {
        errors.push_back(name + ": expected at least " + std::to_string(rule.min_count()) + " entr" +
                         (rule.min_count() == 1 ? "y" : "ies") + ", got " + std::to_string(n));
      }
      for (int k = 0; k < n; ++k) {
        const std::string item = name + "[" + std::to_string(k) + "]";
        if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE) {
          validate_message(*r->MutableRepeatedMessage(&msg, f, k), item, base_dir, errors);
        } else if (has_rule && is_numeric(f)) {
          double v = numeric_value(msg, f, k);
          if (rule.has_min() && v < rule.min()) errors.push_back(item + ": expected >= " + number_text(rule.min()) + ", got " + number_text(v));
          if (rule.has_max() && v > rule.max()) errors.push_back(item + ": expected <= " + number_text(rule.max()) + ", got " + number_text(v));
        } else if (has_rule && f->cpp_type() == gp::FieldDescriptor::CPPTYPE_STRING) {
          std::string v = r->GetRepeatedString(msg, f, k);
          if (rule.nonempty() && v.empty()) errors.push_back(item + ": expected a non-empty string, got \"\"");
          if (rule.path() && !v.empty()) {
            std::string resolved;
            if (resolve_path(v, base_dir, &resolved)) {
              r->SetRepeatedString(&msg, f, k, resolved);
            } else {
              errors.push_back(item + ": expected an existing path, got \"" + v + "\" (resolved to " + resolved + ")");
            }
          }
        }
      }
      continue;
    }

    if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE) {
      if (r->HasField(msg, f)) {
        validate_message(*r->MutableMessage(&msg, f), name, base_dir, errors);
      } else {
        if (has_rule && rule.required()) errors.push_back(name + ": expected a '" + f->name() + " { ... }' block, got none");
        // An absent block means its defaults: check those on a scratch copy,
        // leaving the message as it was (has_x() stays false).
        std::unique_ptr<gp::Message> defaults(r->GetMessage(msg, f).New());
        validate_message(*defaults, name, base_dir, errors);
      }
      continue;
    }
    if (!has_rule) continue;
    // Numeric rules hold for values given in the file and for schema
    // defaults; an unset field without default means "not overridden".
    if (is_numeric(f) && (r->HasField(msg, f) || f->has_default_value())) {
      double v = numeric_value(msg, f, 0);
      if (rule.has_min() && v < rule.min()) errors.push_back(name + ": expected >= " + number_text(rule.min()) + ", got " + number_text(v));
      if (rule.has_max() && v > rule.max()) errors.push_back(name + ": expected <= " + number_text(rule.max()) + ", got " + number_text(v));
    } else if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_STRING) {
      std::string v = r->GetString(msg, f);
      if (rule.nonempty() && v.empty()) errors.push_back(name + ": expected a non-empty string, got \"\"");
      if (rule.path() && !v.empty()) {
        std::string resolved;
        if (resolve_path(v, base_dir, &resolved)) {
          r->SetString(&msg, f, resolved);
        } else {
          errors.push_back(name + ": expected an existing path, got \"" + v + "\" (resolved to " + resolved + ")");
        }
      }
    }
  }
}

}  // namespace

void parse_text(const std::string& text, const std::string& origin, gp::Message& msg) {
  Collector collector(origin, msg.GetDescriptor());
  gp::TextFormat::Parser parser;
  parser.RecordErrorsTo(&collector);
  // Typos must not be ignored: unknown fields and extensions are errors.
  parser.AllowUnknownField(false);
  parser.AllowUnknownExtension(false);
  if (!parser.ParseFromString(text, &msg) || collector.has_errors()) {
    throw ConfigError(collector.text().empty() ? origin + ": cannot parse config" : collector.text());
  }
}

void parse_file(const std::string& path, gp::Message& msg) { parse_text(read_file(path), path, msg); }

void apply_override(const std::string& assignment, gp::Message& msg) {
  const std::string flag = "--set " + assignment;
  auto eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0) throw ConfigError(flag + ": expected field.path=value");
  const std::string path = assignment.substr(0, eq);
  const std::string value = assignment.substr(eq + 1);

  gp::Message* cur = &msg;
  std::string walked;
  size_t pos = 0;
  for (;;) {
    size_t dot = path.find('.', pos);
    std::string part = path.substr(pos, dot == std::string::npos ? std::string::npos : dot - pos);
    int index = -1;
    auto br = part.find('[');
    if (br != std::string::npos) {
      const std::string digits = part.substr(br + 1, part.size() - br - 2);
      auto [end, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), index);
      if (part.back() != ']' || digits.empty() || ec != std::errc() || end != digits.data() + digits.size() ||
          index < 0) {
        throw ConfigError(flag + ": malformed index in '" + part + "': expected name[N] with N >= 0");
      }
      part = part.substr(0, br);
    }
    const gp::Descriptor* d = cur->GetDescriptor();
    const gp::FieldDescriptor* f = d->FindFieldByName(part);
    walked += (walked.empty() ? "" : ".") + part;
    if (f == nullptr) {
      std::vector<std::string> names;
      for (int i = 0; i < d->field_count(); ++i) names.push_back(d->field(i)->name());
      std::string c = closest(part, names);
      throw ConfigError(flag + ": " + d->full_name() + " has no field '" + part + "'" +
                        (c.empty() ? "" : " (did you mean '" + c + "'?)"));
    }
    const gp::Reflection* r = cur->GetReflection();
    const bool last = dot == std::string::npos;
    if (f->is_repeated() && f->cpp_type() != gp::FieldDescriptor::CPPTYPE_MESSAGE) {
      throw ConfigError(flag + ": field '" + walked + "' is a list of values; edit it in the config file");
    }
    if (f->is_repeated() != (index >= 0)) {
      throw ConfigError(flag + ": field '" + walked + "' " +
                        (f->is_repeated() ? "is repeated; give an index, e.g. " + part + "[0]" : "is not repeated"));
    }
    if (f->is_repeated() && index > r->FieldSize(*cur, f)) {
      throw ConfigError(flag + ": index " + std::to_string(index) + " of '" + walked + "' is out of range (size " +
                        std::to_string(r->FieldSize(*cur, f)) + "; use the size to append)");
    }
    if (!last) {
      if (f->cpp_type() != gp::FieldDescriptor::CPPTYPE_MESSAGE) {
        throw ConfigError(flag + ": field '" + walked + "' is not a message");
      }
      if (f->is_repeated()) {
        cur = index == r->FieldSize(*cur, f) ? r->AddMessage(cur, f) : r->MutableRepeatedMessage(cur, f, index);
      } else {
        cur = r->MutableMessage(cur, f);
      }
      pos = dot + 1;
      continue;
    }
    if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE) {
      throw ConfigError(flag + ": field '" + walked + "' is a message; set one of its fields");
    }
    // Parse the value with the text-format rules of the field (numbers, enum
    // names, booleans); strings are taken literally.
    std::string text = value;
    if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_STRING) {
      text.clear();
      text += '"';
      for (char c : value) {
        if (c == '"' || c == '\\') text += '\\';
        text += c;
      }
      text += '"';
    }
    // One value of this one field: anything else in the text is an error.
    std::unique_ptr<gp::Message> scratch(cur->New());
    if (!gp::TextFormat::ParseFieldValueFromString(text, f, scratch.get())) {
      std::string expected = f->enum_type() ? "one of the values of " + f->enum_type()->full_name()
                                            : std::string("a value of type ") + f->type_name();
      throw ConfigError(flag + ": field '" + walked + "': expected " + expected + ", got '" + value + "'");
    }
    r->ClearField(cur, f);
    cur->MergeFrom(*scratch);
    return;
  }
}

void validate(gp::Message& msg, const std::string& origin, const std::string& base_dir) {
  std::vector<std::string> errors;
  validate_message(msg, "", base_dir, errors);
  if (!errors.empty()) {
    std::string text;
    for (const auto& e : errors) text += origin + ": " + e + "\n";
    throw ConfigError(text);
  }
}

void load(const std::string& path, const std::vector<std::string>& overrides, gp::Message& msg) {
  parse_file(path, msg);
  for (const auto& o : overrides) apply_override(o, msg);
  std::string base = fs::path(path).parent_path().string();
  validate(msg, path, base);
}

std::string to_text(const gp::Message& msg) {
  std::string out;
  gp::TextFormat::PrintToString(msg, &out);
  return out;
}

}  // namespace pp::config
