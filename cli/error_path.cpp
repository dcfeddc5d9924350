#include "error_path.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <new>
#include <sstream>

#include "mcscan/core/error.h"

namespace mcscan::cli {
namespace {

namespace fs = std::filesystem;

std::string finite_check(std::string& s) {
  const char* b = s.c_str();
  char* end = nullptr;
  const double v = std::strtod(b, &end);
  if (end == b) return {};  // not a number at all: CLI11's conversion reports it
  if (!std::isfinite(v)) return "must be a finite number (got '" + s + "')";
  return {};
}

std::string unsigned_check(std::string& s) {
  const std::string range = "must be an integer in 0..18446744073709551615 (got '" + s + "')";
  if (s.empty() || s.find_first_not_of("0123456789") != std::string::npos) return range;
  errno = 0;
  (void)std::strtoull(s.c_str(), nullptr, 10);
  return errno == ERANGE ? range : std::string();
}

bool word_at(const std::string& text, std::size_t pos, std::size_t len) {
  auto inner = [](char c) { return std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_'; };
  return (pos == 0 || !inner(text[pos - 1])) && (pos + len >= text.size() || !inner(text[pos + len]));
}

std::vector<std::string> names_of(const CLI::Option* o) {
  std::vector<std::string> n;
  for (const auto& l : o->get_lnames()) n.push_back("--" + l);
  for (const auto& s : o->get_snames()) n.push_back("-" + s);
  if (!o->nonpositional()) n.push_back(o->get_name());
  return n;
}

/// The option of `cmd` that `text` names first (the longest name at that place).
const CLI::Option* option_named_in(const CLI::App* cmd, const std::string& text) {
  const CLI::Option* best = nullptr;
  std::size_t best_pos = std::string::npos, best_len = 0;
  for (const CLI::Option* o : cmd->get_options()) {
    for (const auto& n : names_of(o)) {
      if (n.empty()) continue;
      for (std::size_t p = text.find(n); p != std::string::npos; p = text.find(n, p + 1)) {
        if (!word_at(text, p, n.size())) continue;
        if (p < best_pos || (p == best_pos && n.size() > best_len)) best = o, best_pos = p, best_len = n.size();
        break;
      }
    }
  }
  return best;
}

std::map<const CLI::Option*, std::string>& declared_fields() {
  static std::map<const CLI::Option*, std::string> m;
  return m;
}

/// The option of `cmd` whose name is exactly `field` (or `--field`), or that sets_field names.
const CLI::Option* option_for_field(const CLI::App* cmd, const std::string& field) {
  std::string dashed = field;  // an options struct's field (learn_s) is the option --learn-s
  std::replace(dashed.begin(), dashed.end(), '_', '-');
  for (const CLI::Option* o : cmd->get_options())
    for (const auto& n : names_of(o))
      if (n == field || n == "--" + field || n == "--" + dashed) return o;
  for (const CLI::Option* o : cmd->get_options())
    if (const auto it = declared_fields().find(o); it != declared_fields().end() && it->second == field) return o;
  return nullptr;
}

/// The option of `cmd` given `path` as its value, or a folder holding `path`.
const CLI::Option* option_with_value(const CLI::App* cmd, const std::string& path) {
  for (const CLI::Option* o : cmd->get_options())
    for (const auto& r : o->results()) {
      if (r.empty()) continue;
      if (r == path) return o;
      const std::string dir = r.back() == '/' ? r : r + "/";
      if (path.rfind(dir, 0) == 0) return o;
    }
  return nullptr;
}

std::string command_path(const CLI::App* cmd) {
  std::string s;
  for (const CLI::App* a = cmd; a; a = a->get_parent()) s = a->get_name() + (s.empty() ? "" : " " + s);
  return s.empty() ? "mcscan" : s;
}

std::string help_line(const CLI::App* cmd, const CLI::Option* o) {
  const auto fmt = std::dynamic_pointer_cast<CLI::Formatter>(cmd->get_formatter());
  if (!fmt) return "  " + o->get_name() + "  " + o->get_description() + "\n";
  return fmt->make_option(o, !o->nonpositional());
}

std::size_t edit_distance(const std::string& a, const std::string& b) {
  std::vector<std::size_t> row(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    std::size_t diag = row[0];
    row[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t up = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diag + (a[i - 1] == b[j - 1] ? 0 : 1)});
      diag = up;
    }
  }
  return row[b.size()];
}

/// "did you mean --x?" for an unexpected argument close to an option name.
std::string suggestion(const CLI::App* cmd, const std::string& msg) {
  const std::string key = "not expected: ";
  const auto p = msg.find(key);
  if (p == std::string::npos) return {};
  // The first unexpected token that looks like an option (CLI11 lists them in any order).
  std::istringstream in(msg.substr(p + key.size()));
  std::string arg;
  for (std::string tok; in >> tok;)
    if (tok.rfind("--", 0) == 0) {
      arg = tok.substr(0, tok.find('='));
      break;
    }
  if (arg.empty()) return {};
  std::string best;
  std::size_t best_d = 3;
  for (const CLI::Option* o : cmd->get_options())
    for (const auto& l : o->get_lnames())
      if (const std::size_t d = edit_distance(arg, "--" + l); d < best_d) best_d = d, best = "--" + l;
  return best;
}

void print_help_hint(const CLI::App* cmd, const CLI::Option* o) {
  if (o) std::fputs(help_line(cmd, o).c_str(), stderr);
  std::fprintf(stderr, "Run '%s --help' for all its options.\n", command_path(cmd).c_str());
}

CLI::App* command_of_argv(CLI::App& app, int argc, char** argv) {
  CLI::App* cur = &app;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a.empty() || a[0] == '-') continue;
    auto subs = cur->get_subcommands([&](CLI::App* s) { return s->get_name() == a; });
    if (!subs.empty()) cur = subs.front();
  }
  return cur;
}

CLI::App* parsed_command(CLI::App& app) {
  CLI::App* cur = &app;
  for (auto subs = cur->get_subcommands(); !subs.empty(); subs = cur->get_subcommands()) cur = subs.front();
  return cur;
}

}  // namespace

CLI::Option* sets_field(CLI::Option* option, const std::string& field) {
  declared_fields()[option] = field;
  return option;
}

void sets_fields(CLI::App& app, std::initializer_list<std::pair<const char*, const char*>> option_field) {
  for (const auto& [option, field] : option_field) sets_field(app.get_option(option), field);
}

void harden_options(CLI::App& app) {
  for (CLI::Option* o : app.get_options()) {
    const std::string t = o->get_type_name();
    // First in line (transform = front), so these messages win over a command's range check.
    if (t.rfind("FLOAT", 0) == 0) o->transform(CLI::Validator(finite_check, "", "FINITE"));
    if (t.rfind("UINT", 0) == 0) o->transform(CLI::Validator(unsigned_check, "", "UNSIGNED"));
  }
  for (CLI::App* s : app.get_subcommands([](CLI::App*) { return true; })) harden_options(*s);
}

int report_parse_error(CLI::App& app, int argc, char** argv, const CLI::ParseError& e) {
  const CLI::App* cmd = command_of_argv(app, argc, argv);
  const std::string msg = e.what();
  std::fprintf(stderr, "%s: error: %s\n", command_path(cmd).c_str(), msg.c_str());
  const auto subs = const_cast<CLI::App*>(cmd)->get_subcommands([](CLI::App*) { return true; });
  if (!subs.empty()) {
    // A command of commands (`mcscan`, `mcscan simulate`) without a known one: list them.
    std::fprintf(stderr, "%s commands:\n", command_path(cmd).c_str());
    for (const CLI::App* s : subs) {
      std::string n = s->get_name();
      n.resize(std::max<std::size_t>(n.size() + 1, 15), ' ');
      std::fprintf(stderr, "  %s%s\n", n.c_str(), s->get_description().c_str());
    }
    std::fprintf(stderr, "Run '%s <command> --help' for the options of a command.\n", command_path(cmd).c_str());
    return kExitUsage;
  }
  if (const std::string s = suggestion(cmd, msg); !s.empty()) {
    std::fprintf(stderr, "Did you mean %s?\n", s.c_str());
    print_help_hint(cmd, option_for_field(cmd, s));
    return kExitUsage;
  }
  print_help_hint(cmd, option_named_in(cmd, msg));
  return kExitUsage;
}

int run_reporting_errors(CLI::App& app, const std::function<int()>& run) {
  const CLI::App* cmd = parsed_command(app);
  try {
    return run();
  } catch (const InvalidArgument& e) {
    spdlog::error("{}", e.what());
    const CLI::Option* o = nullptr;
    std::string f = e.field() + "/";
    for (std::size_t p = 0, q; !o && (q = f.find('/', p)) != std::string::npos; p = q + 1)
      o = option_for_field(cmd, f.substr(p, q - p));
    print_help_hint(cmd, o);
    return kExitUsage;
  } catch (const FileError& e) {
    spdlog::error("{}", e.what());
    std::error_code ec;
    const CLI::Option* o = option_with_value(cmd, e.path());
    if (o && !fs::exists(e.path(), ec)) {
      print_help_hint(cmd, o);
      return kExitUsage;
    }
    return kExitFailed;
  } catch (const fs::filesystem_error& e) {
    const std::string p = e.path1().string();
    spdlog::error("{}: {}", p.empty() ? "filesystem" : p, e.code().message());
    if (const CLI::Option* o = p.empty() ? nullptr : option_with_value(cmd, p)) {
      print_help_hint(cmd, o);
      return kExitUsage;
    }
    return kExitFailed;
  } catch (const std::bad_alloc&) {
    spdlog::error("out of memory");
    return kExitFailed;
  } catch (const Error& e) {
    spdlog::error("{}", e.what());
    return kExitFailed;
  } catch (const std::exception& e) {
    spdlog::error("unexpected error: {}", e.what());
    return kExitFailed;
  }
}

}  // namespace mcscan::cli
