#pragma once
namespace mcscan {
constexpr const char* kVersion = "0.1.0";
}
