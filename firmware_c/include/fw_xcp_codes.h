/**
 * @file fw_xcp_codes.h
 * @brief XCP 1.x packet identifiers, command codes and error codes of the firmware's slave
 * (firmware_model/xcp_codes.py; tests hold the two equal through every response).
 */
#ifndef FW_XCP_CODES_H
#define FW_XCP_CODES_H

#define FW_XCP_PID_RES (0xFFu)
#define FW_XCP_PID_ERR (0xFEu)

/* command codes */
#define CMD_CONNECT (0xFFu)
#define CMD_DISCONNECT (0xFEu)
#define CMD_GET_STATUS (0xFDu)
#define CMD_SYNCH (0xFCu)
#define CMD_GET_COMM_MODE_INFO (0xFBu)
#define CMD_SET_REQUEST (0xF9u)
#define CMD_GET_SEED (0xF8u)
#define CMD_UNLOCK (0xF7u)
#define CMD_SET_MTA (0xF6u)
#define CMD_UPLOAD (0xF5u)
#define CMD_SHORT_UPLOAD (0xF4u)
#define CMD_BUILD_CHECKSUM (0xF3u)
#define CMD_DOWNLOAD (0xF0u)
#define CMD_SET_CAL_PAGE (0xEBu)
#define CMD_GET_CAL_PAGE (0xEAu)
#define CMD_GET_PAG_PROCESSOR_INFO (0xE9u)
#define CMD_COPY_CAL_PAGE (0xE4u)
#define CMD_SET_DAQ_PTR (0xE2u)
#define CMD_WRITE_DAQ (0xE1u)
#define CMD_SET_DAQ_LIST_MODE (0xE0u)
#define CMD_GET_DAQ_LIST_MODE (0xDFu)
#define CMD_START_STOP_DAQ_LIST (0xDEu)
#define CMD_START_STOP_SYNCH (0xDDu)
#define CMD_GET_DAQ_CLOCK (0xDCu)
#define CMD_GET_DAQ_PROCESSOR_INFO (0xDAu)
#define CMD_GET_DAQ_RESOLUTION_INFO (0xD9u)
#define CMD_GET_DAQ_EVENT_INFO (0xD7u)
#define CMD_FREE_DAQ (0xD6u)
#define CMD_ALLOC_DAQ (0xD5u)
#define CMD_ALLOC_ODT (0xD4u)
#define CMD_ALLOC_ODT_ENTRY (0xD3u)

/* error codes */
#define ERR_CMD_SYNCH (0x00u)
#define ERR_DAQ_ACTIVE (0x11u)
#define ERR_CMD_UNKNOWN (0x20u)
#define ERR_CMD_SYNTAX (0x21u)
#define ERR_OUT_OF_RANGE (0x22u)
#define ERR_WRITE_PROTECTED (0x23u)
#define ERR_ACCESS_DENIED (0x24u)
#define ERR_ACCESS_LOCKED (0x25u)
#define ERR_PAGE_NOT_VALID (0x26u)
#define ERR_MODE_NOT_VALID (0x27u)
#define ERR_SEGMENT_NOT_VALID (0x28u)
#define ERR_SEQUENCE (0x29u)
#define ERR_DAQ_CONFIG (0x2Au)
#define ERR_MEMORY_OVERFLOW (0x30u)

#endif /* FW_XCP_CODES_H */
