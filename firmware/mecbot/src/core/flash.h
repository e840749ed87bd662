// Constant strings in program memory, without any AVR header in the core.
// On AVR the compiler's own progmem attribute puts them in flash (2 KB RAM is
// too small for the reply texts); elsewhere it is an ordinary string. Reading
// the bytes back is the output port's job (port_write_flash).
#ifndef MECBOT_CORE_FLASH_H
#define MECBOT_CORE_FLASH_H

struct FlashStr; // opaque: a pointer to it is a string in flash

#if defined(__AVR__)
#define MB_IN_FLASH __attribute__((__progmem__))
#else
#define MB_IN_FLASH
#endif

// FS("text"): a const FlashStr* to a string placed in flash.
#define FS(s) (__extension__({ static const char mb_fs_[] MB_IN_FLASH = (s); \
                               reinterpret_cast<const FlashStr *>(&mb_fs_[0]); }))

#endif
